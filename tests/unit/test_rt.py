"""Shell helpers: draining a bus (virtual), filters, echo skipping, the per-tick cap."""

import uuid

import can

from hil_runtime.rt import drain


def _pair():
    ch = f"t-{uuid.uuid4().hex}"
    return can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)


def test_drain_reads_all_filters_and_caps():
    a, b = _pair()
    try:
        for i in range(10):
            a.send(can.Message(arbitration_id=0x100 + (i % 3), data=bytes([i]), is_extended_id=False))
        a.send(can.Message(arbitration_id=0x123, is_error_frame=True))
        out = drain(b, [], accept_ids=frozenset({0x100, 0x101}), skip_ids=frozenset({0x101}))
        assert [f[0] for f in out] == [0x100] * 4  # 0x102 not accepted, 0x101 skipped, error frame dropped
        for i in range(20):
            a.send(can.Message(arbitration_id=0x200, data=bytes([i]), is_extended_id=False))
        first = drain(b, [], max_frames=8)
        rest = drain(b, [])
        assert len(first) == 8 and len(rest) == 12  # nothing lost, just later
        assert [f[1][0] for f in first + rest] == list(range(20))
    finally:
        a.shutdown()
        b.shutdown()
