"""The newest-value slot every stage of the frame path keeps (common/latest.py)."""

from __future__ import annotations

from rwarp.common.latest import Latest


def test_a_new_value_replaces_an_untaken_one_and_is_counted() -> None:
    slot = Latest[int]()
    assert not slot and slot.take() is None
    assert slot.put(1) is False  # nothing was waiting
    assert slot.put(2) is True  # 1 was never taken
    assert slot.put(3) is True
    assert (bool(slot), slot.peek(), slot.superseded) == (True, 3, 2)
    assert slot.take() == 3
    assert not slot and slot.take() is None
    assert slot.put(4) is False and slot.superseded == 2
