"""Replay buffer: packed rows, windows masked at episode starts, ring wrap, export/import."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bcpo_cli.buffer import ReplayBuffer, WindowTracker


def _fill(buf: ReplayBuffer, episodes: list[int]) -> None:
    """Episodes of the given lengths; obs of step t is [t], action [t/10], reward t."""
    t = 0
    for length in episodes:
        start = t
        for i in range(length):
            buf.add(np.array([t], float), np.array([t / 10]), float(t), np.array([t + 1], float),
                    i == length - 1, np.array([1.5]), start)
            t += 1


def test_get_returns_fields():
    buf = ReplayBuffer(100, 1, 1, 1, "cpu")
    _fill(buf, [5])
    b = buf.get(torch.tensor([2, 4]))
    assert b.obs.squeeze(-1).tolist() == [2, 4] and b.next_obs.squeeze(-1).tolist() == [3, 5]
    assert b.rew.tolist() == [2, 4] and b.terminated.tolist() == [0, 1]
    assert b.context.squeeze(-1).tolist() == [1.5, 1.5]
    assert b.log_prob.tolist() == [0.0, 0.0]  # add() without a behaviour log-density stores 0
    assert b.window is None and b.next_window is None  # no windows unless asked for
    b1 = buf.get(torch.tensor([2, 4]), window=1)  # a window of one step is the step itself
    assert b1.window.sar[:, 0, 0].tolist() == [1, 3] and b1.next_window.sar[:, 0, 0].tolist() == [2, 4]
    assert b1.window.mask.tolist() == [[True], [True]]


def test_windows_stop_at_episode_start():
    buf = ReplayBuffer(100, 1, 1, 1, "cpu")
    _fill(buf, [4, 6])  # episode 2 covers absolute steps 4..9
    b = buf.get(torch.tensor([6]), window=3)
    # o_6 = steps 3,4,5 but 3 belongs to episode 1 -> masked
    assert b.window.mask.tolist() == [[False, True, True]]
    assert b.window.sar[0, :, 0].tolist() == [0, 4, 5]  # obs column (masked row zeroed)
    assert b.window.sar[0, :, 2].tolist() == [0, 4, 5]  # reward column
    # o'_6 = steps 4,5,6, all in episode 2
    assert b.next_window.mask.tolist() == [[True, True, True]]
    assert b.next_window.sar[0, :, 0].tolist() == [4, 5, 6]
    first = buf.get(torch.tensor([4]), window=3)
    assert not first.window.mask.any() and first.next_window.mask.tolist() == [[False, False, True]]


def test_ring_wrap_masks_overwritten_steps_and_keeps_newest():
    buf = ReplayBuffer(5, 1, 1, 1, "cpu")
    _fill(buf, [8])
    assert len(buf) == 5 and buf.t == 8
    idx = buf.sample_index(200)
    assert idx.min() >= 3 and idx.max() <= 7
    w = buf.get(torch.tensor([4]), window=3).window
    assert w.mask.tolist() == [[False, False, True]]  # steps 1, 2 were overwritten
    newest = buf.sample_index(100, newest=2)
    assert set(newest.tolist()) <= {6, 7}


def test_export_import_roundtrip():
    buf = ReplayBuffer(50, 1, 1, 1, "cpu")
    _fill(buf, [7, 5])
    a, b = buf.export_rows(0), None
    other = ReplayBuffer(50, 1, 1, 1, "cpu")
    other.import_rows(a)
    _fill(buf, [3])
    b = buf.export_rows(other.t)
    other.import_rows(b)
    assert other.t == buf.t and torch.equal(other.data, buf.data)
    assert torch.equal(other.ep_start, buf.ep_start)


def test_window_tracker_rolls_and_resets():
    tr = WindowTracker(2, 3, 1, "cpu")
    for v in (1.0, 2.0, 3.0, 4.0):
        tr.push(torch.tensor([[v], [10 * v]]))
    assert tr.get().sar[:, :, 0].tolist() == [[2, 3, 4], [20, 30, 40]]
    tr.reset(0)
    tr.push(torch.tensor([[5.0]]), torch.tensor([0]))
    w = tr.get()
    assert w.mask[0].tolist() == [False, False, True] and w.sar[0, 2, 0] == 5
    assert w.mask[1].all()


def test_window_tracker_of_one_step_keeps_the_last_step():
    tr = WindowTracker(2, 1, 2, "cpu")
    assert not tr.get().mask.any()
    tr.push(torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
    tr.push(torch.tensor([[5.0, 6.0], [7.0, 8.0]]))
    w = tr.get()
    assert w.mask.dtype == torch.bool
    assert w.mask.tolist() == [[True], [True]] and w.sar.tolist() == [[[5.0, 6.0]], [[7.0, 8.0]]]


def test_window_tracker_of_no_steps_keeps_nothing():
    tr = WindowTracker(2, 0, 2, "cpu")
    tr.push(torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
    w = tr.get()
    assert w.mask.dtype == torch.bool and not w.mask.any() and not w.sar.any()


def test_log_prob_column_round_trips_and_old_chunks_import_with_zero():
    buf = ReplayBuffer(50, 1, 1, 1, "cpu")
    for t in range(7):  # 7 rows of 7 columns: an old chunk is [7, 6], not square
        buf.add(np.array([t], float), np.array([0.1]), 1.0, np.array([t + 1], float), False, np.array([1.5]),
                0, log_prob=-0.25 * t)
    b = buf.get(torch.tensor([0, 5]), window=3)
    assert b.log_prob.tolist() == [0.0, -1.25] and b.context.squeeze(-1).tolist() == [1.5, 1.5]
    assert b.window.sar.shape[-1] == 3  # the window features stay the first obs+act+1 columns
    other = ReplayBuffer(50, 1, 1, 1, "cpu")
    other.import_rows(buf.export_rows(0))
    assert torch.equal(other.get(torch.arange(7)).log_prob, buf.get(torch.arange(7)).log_prob)
    old = buf.export_rows(0)
    old["data"] = old["data"][:, :-1]  # a chunk saved before the column existed
    assert old["data"].shape == (7, buf.row_dim - 1)
    legacy = ReplayBuffer(50, 1, 1, 1, "cpu")
    legacy.import_rows(old)
    assert legacy.get(torch.arange(7)).log_prob.tolist() == [0.0] * 7
    assert torch.equal(legacy.get(torch.arange(7)).obs, buf.get(torch.arange(7)).obs)


def test_episode_starts_are_exact_integers_past_float32s_range():
    """Absolute step indices pass 2^24 in long runs, where float32 no longer holds every integer."""
    buf = ReplayBuffer(10, 1, 1, 1, "cpu")
    start = 2**24 + 1
    buf.add(np.array([0.0]), np.array([0.0]), 0.0, np.array([1.0]), False, np.array([1.5]), start)
    assert buf.ep_start.dtype == torch.long and int(buf.ep_start[0]) == start


def test_chunks_out_of_order_are_refused():
    buf = ReplayBuffer(50, 1, 1, 1, "cpu")
    _fill(buf, [6])
    other = ReplayBuffer(50, 1, 1, 1, "cpu")
    with pytest.raises(AssertionError, match=r"^chunks must be imported in order$"):
        other.import_rows(buf.export_rows(2))  # rows 2..5 into an empty buffer
    assert other.t == 0


def test_sampling_from_the_newest_rows_and_without_windows_by_default():
    """``newest`` draws from the last ``newest`` rows (at least one, at most all); ``sample`` without
    ``window`` gives no windows (the SAC baselines' batches)."""
    buf = ReplayBuffer(50, 1, 1, 1, "cpu")
    _fill(buf, [10])
    torch.manual_seed(0)
    assert buf.sample_index(64, newest=1).tolist() == [9] * 64
    assert buf.sample_index(64, newest=0).tolist() == [9] * 64
    assert set(buf.sample_index(256, newest=3).tolist()) == {7, 8, 9}
    assert set(buf.sample_index(512, newest=100).tolist()) == set(range(10))
    assert set(buf.sample_index(512).tolist()) == set(range(10))
    b = buf.sample(8)
    assert b.window is None and b.next_window is None and b.obs.shape == (8, 1)


def test_history_rows_match_the_windows():
    buf = ReplayBuffer(8, 1, 1, 1, "cpu")
    _fill(buf, [4, 9])  # ring of 8: steps 5..12 kept; episode 2 is steps 4..12
    idx = torch.tensor([12, 9, 6])
    rows, mask = buf.history(idx, 4)
    assert mask.tolist() == [[True] * 4, [True] * 4, [False, False, True, True]]  # 4 is overwritten
    assert rows[:, :, 0].tolist() == [[9, 10, 11, 12], [6, 7, 8, 9], [0, 0, 5, 6]]
    w = buf.get(idx, window=4).next_window  # o'_t = the k steps ending with t
    assert torch.equal(rows[:, :, : buf.sar_dim], w.sar) and torch.equal(mask, w.mask)


def test_history_keeps_an_episodes_first_step_and_the_buffers_step_0():
    """Known answers at the edges the ring test does not reach (mutation testing found both): the window
    ending at step 6 of an episode that starts at step 4 holds steps 4, 5, 6 with step 4 unmasked (a
    ``>`` for ``>=`` dropped it), and a window of the first episode ending at step 2 reads step 0's own
    row (clamping the masked steps at 1 instead of 0 read step 1 there)."""
    buf = ReplayBuffer(100, 1, 1, 1, "cpu")
    _fill(buf, [4, 9])
    rows, mask = buf.history(torch.tensor([6, 2]), 4)
    assert mask.tolist() == [[False, True, True, True], [False, True, True, True]]
    assert rows[:, :, 0].tolist() == [[0, 4, 5, 6], [0, 0, 1, 2]]
    rows, mask = buf.history(torch.tensor([3]), 4)  # exactly the first episode: steps 0..3
    assert mask.tolist() == [[True] * 4] and rows[0, :, 0].tolist() == [0, 1, 2, 3]
    # the sampled windows at the same edges: o'_t ends with t, o_t with t - 1 (both gather as history)
    idx = torch.tensor([6, 2, 1, 4])
    b = buf.get(idx, window=4)
    rows, mask = buf.history(idx, 4)
    assert torch.equal(rows[:, :, : buf.sar_dim], b.next_window.sar) and torch.equal(mask, b.next_window.mask)
    assert b.window.sar[:, :, 0].tolist() == [[0, 0, 4, 5], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]]
    assert b.window.mask.tolist() == [[False, False, True, True], [False, False, True, True],
                                      [False, False, False, True], [False] * 4]
