"""The IPOL lower-back loader and step detection against its hand-labelled heel strikes."""

import numpy as np
import pytest
from _paths import DATA

from pdrjax.evaluate import step_scores
from pdrjax.io import load_ipol
from pdrjax.pdr import detect_steps

IPOL = DATA / "ipol_gait_lowback"
TRIALS = ["1-1", "11-1", "13-5"]


@pytest.mark.parametrize("name", TRIALS)
def test_trials_load_onto_the_packet_counter_clock(name):
    recording, reference = load_ipol(IPOL / f"{name}_lb.txt")
    raw = np.loadtxt(IPOL / f"{name}_lb.txt", skiprows=2)
    t = np.asarray(recording.t)
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)
    np.testing.assert_allclose(t[[0, -1]], raw[[0, -1], 0] / 100.0)
    # Real packets come through unchanged (the first copy of a repeated one).
    counter, first = np.unique(raw[:, 0], return_index=True)
    rows = np.searchsorted(t * 100.0 + 0.5, counter)
    np.testing.assert_allclose(np.asarray(recording.acc)[rows], raw[first, 1:4])
    assert reference.interpolated.sum() == t.size - counter.size
    # Walking is the labelled bout; standing before it is the still phase.
    walk_t = t[np.asarray(recording.walk)]
    np.testing.assert_allclose([walk_t[0], walk_t[-1]], reference.trial_s, atol=0.011)
    assert np.asarray(recording.still).sum() > 100
    # Heel strikes of both feet, sorted, mostly inside the trial.
    assert np.all(np.diff(reference.heel_strikes_s) > 0)
    assert reference.heel_strikes_s.size == reference.left_s.shape[0] + reference.right_s.shape[0]


def test_default_step_detection_matches_the_labelled_heel_strikes():
    # Measured on all 76 IPOL trials (experiments/run.py experiment=ipol_steps data.path=DIR): mean F1
    # 0.978, min 0.933. On these three: 1.000, 0.968, 0.974.
    scores = []
    for name in TRIALS:
        recording, reference = load_ipol(IPOL / f"{name}_lb.txt")
        steps = detect_steps(recording.acc, fs=recording.fs)
        times = np.asarray(steps.times)[np.asarray(steps.mask)] + float(recording.t[0])
        scores.append(step_scores(times, reference.heel_strikes_s, window_s=reference.trial_s).f1)
    assert min(scores) > 0.96 and np.mean(scores) > 0.975, scores


def test_bad_files_raise_clear_errors(tmp_path):
    source = (IPOL / "13-5_lb.txt").read_text().splitlines()
    meta = (IPOL / "13-5.json").read_text()

    def write(name, lines, with_meta=True):
        path = tmp_path / f"{name}_lb.txt"
        path.write_text("\n".join(lines) + "\n")
        if with_meta:
            (tmp_path / f"{name}.json").write_text(meta)
        return path

    with pytest.raises(FileNotFoundError, match="labels"):
        load_ipol(write("1-1", source, with_meta=False))
    with pytest.raises(ValueError, match="Acquisition frequency"):
        load_ipol(write("1-2", ["garbage", *source[1:]]))
    backwards = [*source[:10], source[3], *source[10:]]
    with pytest.raises(ValueError, match="goes backwards"):
        load_ipol(write("1-3", backwards))
    with pytest.raises(ValueError, match=r"_lb\.txt"):
        load_ipol(tmp_path / "trial.csv")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_ipol(tmp_path / "9-9_lb.txt")
