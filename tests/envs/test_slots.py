from merge_rl.envs.slots import SlotTable


def test_lowest_free_slot_and_release_after_step():
    t = SlotTable(2)
    assert t.assign("a") == 0 and t.assign("b") == 1
    assert t.assign("c") is None  # overflow, not a crash
    t.release(0)
    assert t.assign("c") is None  # a slot freed this step is not reused in the same step
    t.end_step()
    assert t.assign("c") == 0
    assert t.occupied() == [(0, "c"), (1, "b")]


def test_assign_is_idempotent_and_reset_clears():
    t = SlotTable(3)
    assert t.assign("a") == 0 and t.assign("a") == 0
    t.reset()
    assert t.occupied() == [] and t.assign("z") == 0
