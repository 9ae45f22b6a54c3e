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
