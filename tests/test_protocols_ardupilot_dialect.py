"""The project dialect includes ardupilotmega.xml: the ArduPilot-only messages a
real rover streams (MEMINFO, AHRS2, EKF_STATUS_REPORT, ...) parse as valid,
out-of-profile messages (counted as ignored), not as unknown ids or drops."""

from protocols.codec import MavCodec
from protocols.mavlink import fleet_v20 as d


def _pack(msg, sysid=1):
    mav = d.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return msg.pack(mav)


def test_ardupilot_only_messages_are_ignored_not_dropped():
    frames = [
        _pack(d.MAVLink_meminfo_message(brkval=0, freemem=40000)),
        _pack(d.MAVLink_ahrs2_message(roll=0.0, pitch=0.0, yaw=1.0, altitude=0.0, lat=0, lng=0)),
        _pack(d.MAVLink_hwstatus_message(Vcc=5000, I2Cerr=0)),
    ]
    codec = MavCodec(system_id=255, component_id=190)
    for f in frames * 3:
        codec.feed(f)
    c = codec.counters
    assert c.unknown_id == 0 and c.dropped == 0, c.as_dict()
    assert c.ignored == 9
    assert {"MEMINFO", "AHRS2", "HWSTATUS"} <= set(codec.ignored_types)
    # EKF_STATUS_REPORT is decoded since issue 9 (the bring-up waits for its position flags)
    ekf = _pack(d.MAVLink_ekf_status_report_message(flags=0x1F, velocity_variance=0.1, pos_horiz_variance=0.1,
                                                    pos_vert_variance=0.1, compass_variance=0.1,
                                                    terrain_alt_variance=0.1))
    (ev,) = codec.feed(ekf)
    assert ev.flags == 0x1F and ev.position_ok


def test_a_truly_unknown_id_is_still_counted():
    frame = bytearray(_pack(d.MAVLink_meminfo_message(brkval=0, freemem=1)))
    frame[7:10] = (0x11, 0x22, 0x33)  # message id 0x332211: in no dialect
    codec = MavCodec(system_id=255, component_id=190)
    codec.feed(bytes(frame))
    assert codec.counters.unknown_id == 1
