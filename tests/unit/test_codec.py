"""The DBC-driven codec, and the DBC as single source of truth."""

from pathlib import Path

import cantools
import pytest

from trms_rt.errors import ConfigError
from trms_rt.protocol.codec import Protocol

DBC = Path(__file__).resolve().parents[2] / "config" / "trms.dbc"


@pytest.fixture(scope="module")
def proto():
    return Protocol.load(DBC, counts_per_rev=4096)


def test_dbc_is_read_by_cantools_with_cycle_times(proto):
    db = cantools.database.load_file(str(DBC))
    assert {m.name for m in db.messages} >= set(proto.frames)
    assert proto.frames["CMD"].cycle_s == 0.01 and proto.frames["HB_IONODE"].cycle_s == 0.1
    assert proto.node_timeout_cycles == 3


def test_round_trip_with_crc(proto):
    data = proto.encode("CMD", {"Arm": 1, "Cycle": 513, "VoltageTail": -1.2345, "VoltageMain": 2.5}, counter=7)
    d = proto.decode(proto.frames["CMD"].frame_id, data)
    assert d.crc_ok and d.in_range and d.counter == 7
    assert d.values["VoltageTail"] == pytest.approx(-1.2345, abs=1e-4)
    assert d.values["Cycle"] == 513


def test_angles_are_encoder_counts(proto):
    res = 2 * 3.141592653589793 / 4096
    data = proto.encode("MEAS_ANGLES", {"NodeState": 2, "Yaw": 123 * res, "Pitch": -321 * res}, counter=0)
    raw = int.from_bytes(data[2:5], "little", signed=True)
    assert raw == 123


@pytest.mark.parametrize("value", [2.6, -3.0, float("nan"), float("inf")])
def test_out_of_range_or_nan_is_never_encoded(proto, value):
    with pytest.raises(ValueError, match="not sent"):
        proto.encode("CMD", {"Arm": 1, "Cycle": 0, "VoltageTail": value, "VoltageMain": 0.0})


def test_corruption_and_range_are_detected(proto):
    data = bytearray(proto.encode("MEAS_ANGLES", {"NodeState": 2, "Yaw": 0.1, "Pitch": 0.2}, counter=1))
    data[3] ^= 0x10
    assert not proto.decode(proto.frames["MEAS_ANGLES"].frame_id, bytes(data)).crc_ok
    data = bytearray(proto.encode("MEAS_ANGLES", {"NodeState": 2, "Yaw": 0.1, "Pitch": 0.2}, counter=1))
    data[2:5] = (0x7FFFFF).to_bytes(3, "little")
    assert not proto.decode(proto.frames["MEAS_ANGLES"].frame_id, bytes(data)).in_range
    assert proto.decode(0x123, bytes(8)) is None


def test_missing_dbc(tmp_path):
    with pytest.raises(ConfigError, match="bus.dbc_file.*not found"):
        Protocol.load(tmp_path / "none.dbc")


def test_broken_dbc(tmp_path):
    p = tmp_path / "bad.dbc"
    p.write_text("BO_ this is not a dbc")
    with pytest.raises(ConfigError, match="not a valid DBC"):
        Protocol.load(p)


def test_dbc_missing_frame_or_data_id(tmp_path):
    text = DBC.read_text()
    p = tmp_path / "a.dbc"
    p.write_text(text.replace('BA_ "E2EDataID" BO_ 256 4352;\n', ""))
    with pytest.raises(ConfigError, match="CMD has a CRC but no E2EDataID"):
        Protocol.load(p)
    p.write_text(text.replace("SG_ ROT_Cycle", "SG_ ROT_Cyc"))
    with pytest.raises(ConfigError, match="MEAS_ROTOR lacks signal"):
        Protocol.load(p)


def test_encoder_scaling_must_match_config():
    with pytest.raises(ConfigError, match="encoder_counts_per_rev 2048"):
        Protocol.load(DBC, counts_per_rev=2048)


def _value_strategy(sig):
    """Values cantools and the compiled codec must agree on: the DBC range, its edges, raw steps."""
    from hypothesis import strategies as st

    lo, hi = sig.minimum, sig.maximum
    if sig.scale == 1 and sig.offset == 0:
        return st.integers(int(lo), int(hi))
    steps = st.integers(round(lo / sig.scale), round(hi / sig.scale)).map(lambda r: r * sig.scale)
    halves = st.integers(round(lo / sig.scale), round(hi / sig.scale) - 1).map(lambda r: (r + 0.5) * sig.scale)
    return st.one_of(st.floats(lo, hi), steps, halves, st.sampled_from([lo, hi, 0.0, -0.0])).filter(
        lambda v: lo <= v <= hi
    )


@pytest.mark.parametrize(
    "name", ["SYNC", "CMD", "MEAS_ANGLES", "MEAS_ROTOR", "HB_CONTROLLER", "HB_IONODE", "EMU_RESET", "EMU_RESET_ACK"]
)
def test_compiled_codec_matches_cantools_on_random_values(proto, name):
    # the compiled frame codec must give cantools' bytes (padding, rounding of halves, signs) and,
    # for any payload at all, cantools' values, counter, CRC verdict and range verdict
    from hypothesis import given, settings
    from hypothesis import strategies as st

    spec = proto.frames[name]
    sent = [s for s in spec.message.signals if s.name[len(spec.prefix) + 1 :] not in ("CRC", "Counter")]
    values = st.fixed_dictionaries({s.name[len(spec.prefix) + 1 :]: _value_strategy(s) for s in sent})

    @settings(max_examples=400, deadline=None, database=None)
    @given(values, st.integers(0, 100), st.binary(min_size=spec.length, max_size=spec.length))
    def agree(vals, counter, payload):
        frame = proto.encode(name, vals, counter)
        assert frame == proto.reference_encode(name, vals, counter)
        assert proto.decode(spec.frame_id, frame) == proto.reference_decode(spec.frame_id, frame)
        assert proto.decode(spec.frame_id, payload) == proto.reference_decode(spec.frame_id, payload)

    agree()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e9, "1.0", None, [1.0], complex(1, 0)])
def test_compiled_codec_refuses_what_cantools_path_refused(proto, bad):
    # a value that is not a finite number within the DBC range is never sent, with the signal named
    values = {"Arm": 1, "Cycle": 1, "VoltageTail": bad, "VoltageMain": 0.0}
    with pytest.raises(ValueError, match=r"CMD\.VoltageTail = .* outside the DBC range .* not sent"):
        proto.encode("CMD", values)
    with pytest.raises(ValueError, match=r"CMD\.VoltageMain = None"):
        proto.encode("CMD", {"Arm": 1, "Cycle": 1, "VoltageTail": 0.0})
