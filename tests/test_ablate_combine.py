"""benchmarks/ablate_targets.py --combine: one table from per-variant result files (the GPU plan
runs one process per variant), checked against plain loops on random evaluation histories."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT


def ablate_targets():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import ablate_targets

    return ablate_targets


def variant(bootstrap, truncation, history, steps_per_eval=1000, seed=0):
    final = history[-1]
    return dict(bootstrap=bootstrap, truncation=truncation, task="CartpoleSwingup", seed=seed,
                steps_per_eval=steps_per_eval, env_steps=steps_per_eval * len(history),
                device="cpu", mean=float(np.mean(final)), std=float(np.std(final)),
                per_seed=final, history=history)


def combine(tmp_path, rows, late):
    """The command line, on one file per variant: the combined rows and what it printed."""
    paths = []
    for i, row in enumerate(rows):
        paths.append(tmp_path / f"v{i}.json")
        paths[-1].write_text(json.dumps([row]))
    out = tmp_path / "combined.json"
    result = subprocess.run([sys.executable, "benchmarks/ablate_targets.py", "--late", str(late),
                             "--out", str(out), "--combine", *map(str, paths)],
                            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(out.read_text()), result.stdout


def reference(histories, late):
    """Per variant: the late mean and s.e. over seeds, and the paired difference to the first."""
    lates = []
    for h in histories:
        n = min(len(x) for x in histories)
        evals = h[:n][-late:]
        lates.append([sum(e[s] for e in evals) / len(evals) for s in range(len(h[0]))])
    out = []
    for late_v in lates:
        diffs = [a - b for a, b in zip(late_v, lates[0])]
        out.append((np.mean(late_v), np.std(late_v, ddof=1) / np.sqrt(len(late_v)),
                    np.mean(diffs), np.std(diffs, ddof=1) / np.sqrt(len(diffs))))
    return out


def test_combine_matches_reference(tmp_path):
    rng = np.random.default_rng()
    names = [("greedy", "bootstrap"), ("executed", "bootstrap"), ("greedy", "terminal")]
    histories = [rng.normal(500, 100, size=(6, 4)).tolist() for _ in names]
    rows, stdout = combine(tmp_path, [variant(*n, h) for n, h in zip(names, histories)], late=3)
    for i, (row, (m, se, d, dse)) in enumerate(zip(rows, reference(histories, 3))):
        assert row["late_evals"] == 3
        np.testing.assert_allclose([row["late_mean"], row["late_se"]], [m, se], rtol=1e-9)
        if i == 0:
            assert row["late_diff"] is None
        else:
            np.testing.assert_allclose([row["late_diff"], row["late_diff_se"]], [d, dse], rtol=1e-9)
    assert "minus greedy/bootstrap's, paired by seed" in stdout
    assert f"| executed | bootstrap | {rows[1]['mean']:.1f} ± {rows[1]['std']:.1f} |" in stdout


def test_combine_cut_short_compares_at_equal_steps(tmp_path):
    rng = np.random.default_rng()
    full = rng.normal(0, 10, size=(5, 2)).tolist()
    short = rng.normal(0, 10, size=(3, 2)).tolist()  # this variant's process was stopped early
    rows, stdout = combine(tmp_path, [variant("greedy", "bootstrap", full),
                                      variant("greedy", "terminal", short)], late=2)
    assert "compared at the first 3 evaluations (3e+03 env steps)" in stdout
    assert [len(r["history"]) for r in rows] == [3, 3] and rows[0]["env_steps"] == 3000
    assert rows[0]["per_seed"] == [round(x, 1) for x in full[2]]
    (m0, *_), (m1, se1, d, dse) = reference([full[:3], short], 2)
    np.testing.assert_allclose([rows[0]["late_mean"], rows[1]["late_mean"], rows[1]["late_diff"]],
                               [m0, m1, d], rtol=1e-9)


def test_combine_refuses_what_cannot_be_paired(tmp_path):
    h = np.zeros((3, 2)).tolist()
    cases = [
        ([variant("greedy", "bootstrap", h), variant("greedy", "bootstrap", h)], "more than once"),
        ([variant("greedy", "bootstrap", h), variant("greedy", "terminal", h, seed=5)],
         "differ in seed"),
        ([variant("greedy", "bootstrap", h), variant("greedy", "terminal", h, steps_per_eval=500)],
         "differ in steps_per_eval"),
        ([variant("greedy", "bootstrap", h), '[{"bootstrap": "greedy", "trunc'], "Cannot read"),
        ([{k: v for k, v in variant("greedy", "bootstrap", h).items() if k != "seed"}],
         "older ablate_targets.py"),
        ([variant("greedy", "bootstrap", h), variant("greedy", "terminal", np.zeros((3, 4)).tolist())],
         "same seeds"),
    ]
    for i, (rows, message) in enumerate(cases):  # in process: one sentence each, as SystemExit
        paths = []
        for j, row in enumerate(rows):
            paths.append(tmp_path / f"{i}_{j}.json")
            paths[-1].write_text(row if isinstance(row, str) else json.dumps([row]))
        with pytest.raises(SystemExit, match=message):
            ablate_targets().combine(paths, 3, None)


def test_variant_still_training_is_paired_at_its_own_evaluations():
    """In one process the file is rewritten after every evaluation: a variant part-way through
    is compared with the first variant's evaluations up to the same point."""
    summarise = ablate_targets().summarise
    rng = np.random.default_rng()
    first, partial = rng.normal(size=(6, 3)), rng.normal(size=(4, 3))
    rows = summarise([variant("greedy", "bootstrap", first.tolist()),
                      variant("executed", "bootstrap", partial.tolist())], late=2)
    expected = partial[2:4].mean(0) - first[2:4].mean(0)
    assert rows[1]["late_diff"] == pytest.approx(expected.mean())
    assert rows[1]["late_diff_se"] == pytest.approx(expected.std(ddof=1) / np.sqrt(3))
    assert rows[0]["late_mean"] == pytest.approx(first[4:].mean())
