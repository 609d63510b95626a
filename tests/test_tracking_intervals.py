import numpy as np
import pytest

from evgrasp.events import EVENT_DTYPE, make_events
from evgrasp.tracking import INTERVAL_DTYPE, transition_intervals
from evgrasp.tracking.synth import synthetic_leds


def reference_intervals(events, width):
    """Brute force, one event at a time, straight from the rules of Section III-B."""
    state, last = {}, {}
    out = []
    for e in events:
        i = (int(e["x"]), int(e["y"]))
        on = int(e["p"]) == 1
        if i not in state:
            state[i] = "+" if on else "-"
            continue
        if on and state[i] == "-":
            state[i], kind = "+", "p"
        elif not on and state[i] == "+":
            state[i], kind = "-", "n"
        else:
            continue
        t = int(e["t"])
        if (i, kind) in last:
            out.append((t, i[0], i[1], t - last[(i, kind)]))
        last[(i, kind)] = t
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_intervals_match_reference_on_random_streams(seed):
    rng = np.random.default_rng(seed)
    n, w, h = 5000, 7, 5
    ev = make_events(np.sort(rng.integers(0, 20000, n)), rng.integers(0, w, n), rng.integers(0, h, n),
                     rng.integers(0, 2, n))
    before = ev.copy()
    got = transition_intervals(ev, w, h)
    ref = reference_intervals(ev, w)
    assert got.dtype == INTERVAL_DTYPE
    assert len(got) == len(ref) > 100
    assert [tuple(int(v) for v in r) for r in got] == ref
    assert np.array_equal(ev, before)  # input unchanged
    assert np.all(np.diff(got["t"]) >= 0)


def test_hand_worked_single_pixel():
    # Fig. 6 style: ON ON OFF ON OFF OFF ON at one pixel.
    t = [10, 20, 30, 40, 50, 60, 70]
    p = [1, 1, 0, 1, 0, 0, 1]
    ev = make_events(t, [3] * 7, [2] * 7, p)
    got = transition_intervals(ev, 8, 8)
    # state "+" at 10; n at 30; p at 40; n at 50 (dt 20); p at 70 (dt 30)
    assert got["t"].tolist() == [50, 70]
    assert got["dt_us"].tolist() == [20, 30]
    assert got["x"].tolist() == [3, 3] and got["y"].tolist() == [2, 2]


def test_blinking_led_intervals_are_the_period():
    ev, _ = synthetic_leds(100_000, [[50, 60], [100, 60], [50, 120], [100, 120]], jitter_us=5.0, noise_hz=0.0,
                           rng=3)
    iv = transition_intervals(ev, 240, 180)
    assert len(iv) > 0
    for cx, period in [(50, 3000), (100, 3800)]:
        sel = (iv["x"] == cx) & (iv["y"] == 60)
        assert np.all(np.abs(iv["dt_us"][sel] - period) <= 20)


def test_empty_and_unsorted_input():
    assert transition_intervals(np.zeros(0, EVENT_DTYPE), 4, 4).dtype == INTERVAL_DTYPE
    rng = np.random.default_rng(5)
    ev = make_events(np.sort(rng.integers(0, 5000, 500)), rng.integers(0, 3, 500), rng.integers(0, 3, 500),
                     rng.integers(0, 2, 500))
    shuffled = ev[rng.permutation(len(ev))]
    # Stable sort of shuffled events differs only in order of equal times; compare with the reference on the
    # sorted-by-t (stable) version of the shuffled input.
    ref = reference_intervals(shuffled[np.argsort(shuffled["t"], kind="stable")], 3)
    assert [tuple(int(v) for v in r) for r in transition_intervals(shuffled, 3, 3)] == ref


def test_bad_input_raises():
    with pytest.raises(ValueError):
        transition_intervals(np.zeros(3), 4, 4)
    with pytest.raises(ValueError):
        transition_intervals(make_events([1], [9], [0], [1]), 4, 4)
