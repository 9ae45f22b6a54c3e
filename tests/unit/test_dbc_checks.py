"""A DBC that does not describe the protocol the config needs is refused, naming the signal."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trms_rt.config import Config
from trms_rt.errors import ConfigError, DbcError
from trms_rt.protocol.codec import DbcExpectations, Protocol

DBC = (Path(__file__).resolve().parents[2] / "config" / "trms.dbc").read_text()
EXPECT = DbcExpectations.of(Config())


def load(tmp_path, text: str):
    p = tmp_path / "x.dbc"
    p.write_text(text)
    return Protocol.load(p, expect=EXPECT)


def test_the_shipped_dbc_passes(tmp_path):
    assert load(tmp_path, DBC).node_timeout_cycles == 3


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("ANG_Pitch : 40|24@1- (0.00153398078788564,0)", "ANG_Pitch : 40|24@1- (0.0031,0)", "ANG_Pitch scale"),
        ("ROT_OmegaMain : 48|16@1- (0.05,0)", "ROT_OmegaMain : 48|16@1- (0.1,0)", "ROT_OmegaMain scale"),
        ("CMD_VoltageTail : 32|16@1- (0.0001,0)", "CMD_VoltageTail : 32|16@1- (0.001,0)", "CMD_VoltageTail scale"),
        (
            "CMD_VoltageMain : 48|16@1- (0.0001,0) [-2.5|2.5]",
            "CMD_VoltageMain : 48|16@1- (0.0001,0.5) [-2.5|2.5]",
            "offset",
        ),
        (
            "CMD_VoltageMain : 48|16@1- (0.0001,0) [-2.5|2.5]",
            "CMD_VoltageMain : 48|16@1- (0.0001,0) [-2|2]",
            "does not cover ±2.5",
        ),
        ("HBN_BootCount : 24|8@1+", "HBN_BootCount : 31|8@0+", "big_endian"),
        ("ANG_Yaw : 16|24@1-", "ANG_Yaw : 16|24@0-", "overlapping"),  # cantools' own check
        ("ROT_OmegaTail : 32|16@1-", "ROT_OmegaTail : 32|16@1+", "unsigned"),
        ("ANG_Yaw : 16|24@1-", "ANG_Yaw : 16|16@1-", "16 bits"),
        ("BO_ 386 MEAS_ROTOR", "BO_ 385 MEAS_ROTOR", "share ID 0x181"),
        ('BA_ "E2EDataID" BO_ 386 4482;', 'BA_ "E2EDataID" BO_ 386 4481;', "share E2EDataID 4481"),
        ('BA_ "NodeTimeoutCycles" BU_ IONODE 3;', 'BA_ "NodeTimeoutCycles" BU_ IONODE -1;', "NodeTimeoutCycles -1"),
        ('BA_ "NodeTimeoutCycles" BU_ IONODE 3;', 'BA_ "NodeTimeoutCycles" BU_ IONODE 100000;', "NodeTimeoutCycles"),
        (" 386", " 2147484034", "standard IDs only"),  # every line naming MEAS_ROTOR's ID
        ("HBC_Counter : 8|4@1+", "HBC_Counter : 12|4@1+", "HBC_Counter is at bit 12"),
        ("BO_ 256 CMD: 8 CONTROLLER", "BO_ 256 CMD: 65536 CONTROLLER", "at most 64"),  # cantools would take minutes
        ("SYNC_Cycle : 0|16@1+", "SYNC_Cycle : 4294967296|16@1+", "start bit 4294967296"),
        ("ROT_Counter : 8|4@1+", "ROT_Counter : 8|3@1+", "ROT_Counter is at bit 8, 3 bits"),
        ("BO_ 1794 HB_IONODE: 4 IONODE", "BO_ 1794 HB_IONODE: 5 IONODE", "needs 4"),
        ('BA_ "E2EDataID" BO_ 256 4352;', "", "no E2EDataID"),
        ('BA_ "GenMsgCycleTime" BO_ 1794 100;', 'BA_ "GenMsgCycleTime" BO_ 1794 1000;', "node_heartbeat_timeout_s"),
        (" SG_ ANG_Pitch :", ' SG_ ANG_Extra : 64|0@1+ (1,0) [0|0] "" CONTROLLER\n SG_ ANG_Pitch :', ""),
    ],
)
def test_each_wrong_layout_is_refused_with_the_signal_named(tmp_path, old, new, words):
    assert old in DBC
    with pytest.raises(ConfigError) as exc:
        load(tmp_path, DBC.replace(old, new))
    assert words in str(exc.value), str(exc.value)


def test_a_dbc_pasted_twice_or_another_frame_on_a_protocol_id_is_refused(tmp_path, caplog):
    body = DBC[DBC.index("BO_ 128 SYNC") : DBC.index("CM_ BO_ 128")]
    twice = DBC.replace(body, body + body)  # every frame defined twice: cantools keeps the last, silently
    with pytest.raises(DbcError) as exc:
        load(tmp_path, twice)
    assert sum("is defined twice" in p for p in exc.value.problems) == 8, exc.value.problems
    assert "Overwriting message" not in caplog.text  # the problems say it, once
    other = 'BO_ 256 OTHER_DEVICE: 8 CONTROLLER\n SG_ OTH_X : 0|8@1+ (1,0) [0|255] "" IONODE\n\n'
    with pytest.raises(DbcError, match="frames CMD and OTHER_DEVICE share ID 0x100"):
        load(tmp_path, DBC.replace("BO_ 385 MEAS_ANGLES", other + "BO_ 385 MEAS_ANGLES"))
    extra = other.replace("BO_ 256", "BO_ 300")  # a frame the protocol does not use, on its own ID: fine
    assert load(tmp_path, DBC.replace("BO_ 385 MEAS_ANGLES", extra + "BO_ 385 MEAS_ANGLES")).node_timeout_cycles == 3


def test_every_problem_is_listed(tmp_path):
    text = DBC.replace("ROT_OmegaMain : 48|16@1- (0.05,0)", "ROT_OmegaMain : 48|16@1- (0.1,0)").replace(
        'BA_ "E2EDataID" BO_ 386 4482;', 'BA_ "E2EDataID" BO_ 386 4481;'
    )
    with pytest.raises(DbcError) as exc:
        load(tmp_path, text)
    assert len(exc.value.problems) == 2


def test_a_voltage_limit_above_the_dbc_range_is_refused(tmp_path):
    exp = EXPECT._replace(voltage_limit_V=5.0)
    p = tmp_path / "x.dbc"
    p.write_text(DBC)
    with pytest.raises(DbcError, match="CMD_VoltageTail range .* does not cover ±5"):
        Protocol.load(p, expect=exp)


NUMBER = re.compile(r"-?\d+(\.\d+)?")


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_any_number_changed_loads_or_is_a_config_error(tmp_path_factory, data):
    spots = [m.span() for m in NUMBER.finditer(DBC)]
    a, b = data.draw(st.sampled_from(spots))
    new = data.draw(st.sampled_from(["-1", "0", "1", "7", "65536", "4294967296", "0.5", "1e9", "x", ""]))
    p = tmp_path_factory.mktemp("dbc") / "f.dbc"
    p.write_text(DBC[:a] + new + DBC[b:])
    try:
        Protocol.load(p, expect=EXPECT)
    except ConfigError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(DBC) - 1), st.text(max_size=6))
def test_any_text_spliced_in_loads_or_is_a_config_error(tmp_path_factory, at, junk):
    p = tmp_path_factory.mktemp("dbc") / "f.dbc"
    p.write_text(DBC[:at] + junk + DBC[at:])
    try:
        Protocol.load(p, expect=EXPECT)
    except ConfigError:
        pass


def test_the_dbc_carries_the_protocol_version(tmp_path):
    # 1.1 in the shipped DBC; none (a DBC written before 1.1) reads as 1.0; another major is refused
    assert load(tmp_path, DBC).version == "1.1"
    old = "\n".join(line for line in DBC.splitlines() if "ProtocolVersion" not in line)
    assert load(tmp_path, old).version == "1.0"
    with pytest.raises(DbcError, match=r"ProtocolVersion 2\.0 is not protocol 1\.x: this trms-rt speaks 1\.1"):
        load(tmp_path, DBC.replace('BA_ "ProtocolVersion" "1.1";', 'BA_ "ProtocolVersion" "2.0";'))
    with pytest.raises(DbcError, match=r"ProtocolVersion 'one' is not MAJOR\.MINOR"):
        load(tmp_path, DBC.replace('BA_ "ProtocolVersion" "1.1";', 'BA_ "ProtocolVersion" "one";'))
