"""ICD section 6 through the shipped DBC: golden frames for every message, DLC and id checks."""

from __future__ import annotations

import pytest

from protocols import can

# (name, fields, data hex), little-endian as the ICD says; bytes worked out by hand
GOLDEN = [
    ("DRIVE_CMD", {"left_speed": 300, "right_speed": -300, "seq": 7, "enable": 1},
     "2c 01 d4 fe 07 01"),
    ("DRIVE_FB", {"left_count": -2, "right_count": 2048, "seq_echo": 7, "status": 1,
                  "counter": 255}, "fe ff 00 08 07 01 ff 00"),
    ("NAV_POSE", {"x": 1000, "y": -1, "theta": 1.5708, "counter": 3, "status": 0},
     "e8 03 ff ff 5c 3d 03 00"),
    ("NAV_RATE", {"yaw_rate": -0.1, "speed": 450}, "18 fc c2 01"),
    ("SONAR_A", {"range_1": 150, "range_2": 0, "range_3": 10700, "range_4": 4096},
     "96 00 00 00 cc 29 00 10"),
    ("SONAR_B", {"range_5": 1, "range_6": 256, "range_7": 65535, "range_8": 0},
     "01 00 00 01 ff ff 00 00"),
    ("HEARTBEAT_PC104", {"state": 5}, "05"),
    ("HEARTBEAT_DRIVE", {"state": 0x7F}, "7f"),
    ("HEARTBEAT_NAV", {"state": 4}, "04"),
    ("HEARTBEAT_SONAR", {"state": 5}, "05"),
]
IDS = {"DRIVE_CMD": 0x101, "DRIVE_FB": 0x181, "NAV_POSE": 0x201, "NAV_RATE": 0x202,
       "SONAR_A": 0x301, "SONAR_B": 0x302, "HEARTBEAT_PC104": 0x701, "HEARTBEAT_DRIVE": 0x702,
       "HEARTBEAT_NAV": 0x703, "HEARTBEAT_SONAR": 0x704}


@pytest.mark.parametrize("name,fields,hexdata", GOLDEN)
def test_golden_frames(name, fields, hexdata):
    fid, data = can.encode(name, fields)
    assert fid == IDS[name] and data.hex(" ") == hexdata
    back_name, back = can.decode(fid, data)
    assert back_name == name
    for k, v in fields.items():
        assert back[k] == pytest.approx(v, abs=1e-4)


def test_every_icd_message_is_in_the_dbc_with_its_dlc():
    db = can.database()
    dlc = {"DRIVE_CMD": 6, "DRIVE_FB": 8, "NAV_POSE": 8, "NAV_RATE": 4, "SONAR_A": 8,
           "SONAR_B": 8}
    for m in db.messages:
        assert m.frame_id == IDS[m.name] and not m.is_extended_frame
        assert m.length == dlc.get(m.name, 1)
        assert all(s.byte_order == "little_endian" for s in m.signals)
    assert {m.name for m in db.messages} == set(IDS)


def test_theta_resolution_is_a_tenth_of_a_milliradian():
    _, data = can.encode("NAV_POSE", {"x": 0, "y": 0, "theta": -3.1416, "counter": 0,
                                      "status": 0})
    assert int.from_bytes(data[4:6], "little", signed=True) == -31416


def test_wrong_dlc_and_unknown_id_are_errors_to_count():
    with pytest.raises(can.WrongDlc, match="DRIVE_CMD .*DLC 5"):
        can.decode(0x101, bytes(5))
    with pytest.raises(can.UnknownId, match="0x123"):
        can.decode(0x123, bytes(8))
    with pytest.raises(Exception):  # noqa: B017 - cantools refuses out-of-range values
        can.encode("DRIVE_CMD", {"left_speed": 40000, "right_speed": 0, "seq": 0, "enable": 1})
