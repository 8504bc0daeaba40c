"""``jaxpalp process``: recordings of the three formats + labels to a calibration CSV or
campaign, the features against the signal pipeline run directly, the plot, and every
refusal (exit 2, nothing written)."""

import csv
import fcntl
import json
from pathlib import Path

import numpy as np
import pytest

from hw.rig import SweepCommand
from hw.simrig import SimRig
from jaxpalp.cli import main
from jaxpalp.recording import save_csv_dir, save_netcdf, save_npz
from jaxpalp.signal import process
from jaxpalp.sim.campaign_io import load_campaign

# lateral sweeps (the longitudinal pipeline runs in test_calibrate) x 2 stiffnesses x
# (2 mm, none) x 2 trials, the paper's 120 mm sweeps, nodule at (20, 60)
K = (0.68, 0.87)


@pytest.fixture(scope="module")
def lab(shared_tmp):
    """A lab's folder: 8 recordings (.nc, 2 .npz, 2 CSV directories) and their labels,
    written once for all xdist workers (a file lock in their shared temporary directory)."""
    shared = shared_tmp
    with open(shared / "process-lab.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            return _lab(shared / "process-lab")
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _lab(root):
    from jaxpalp.recording import load_csv_dir, load_netcdf, load_npz

    if (root / "labels.csv").exists():
        load = {".nc": load_netcdf, ".npz": load_npz}
        with open(root / "labels.csv") as fh:
            names = [r["recording"] for r in csv.DictReader(fh)]
        return root, {n: load.get(Path(n).suffix, load_csv_dir)(root / n) for n in names}
    root.mkdir()
    rig = SimRig(2.0, (20.0, 60.0), seed=5, model="table")
    rows, recs, seq = [], {}, 0
    for d in ("lateral",):
        for k in K:
            for over in (True, False):
                for t in range(2):
                    start = ((20.0, 0.0) if over else (20.0, -150.0 + 10 * t)) \
                        if d == "lateral" else ((44.0, 60.0) if over else (44.0, -40.0))
                    rig.set_stiffness(k)
                    rec = rig.sweep(SweepCommand(seq, d, k, start, 120.0, 30.0,
                                                 25.0 if d == "lateral" else 4.0))
                    name = f"{d[:3]}_{k}_{'d2' if over else 'none'}_{t}"
                    if seq in (1, 6):
                        path = root / "npz" / f"{name}.npz"
                        path.parent.mkdir(exist_ok=True)
                        save_npz(rec, path)
                    elif seq in (3, 4):
                        path = root / "csv" / name
                        save_csv_dir(rec, path)
                    else:
                        path = root / "nc" / f"{name}.nc"
                        path.parent.mkdir(exist_ok=True)
                        save_netcdf(rec, path)
                    rows.append((str(path.relative_to(root)), "2" if over else ""))
                    recs[str(path.relative_to(root))] = rec
                    seq += 1
    with open(root / "labels.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["recording", "depth_mm"])
        w.writerows(rows)
    return root, recs


def test_csv_and_campaign_match_the_pipeline_run_directly(lab, tmp_path, capsys):
    root, recs = lab
    out = tmp_path / "cal.csv"
    assert main(["process", str(root / "nc"), str(root / "npz"), str(root / "csv"),
                 "--labels", str(root / "labels.csv"), "--out", str(out),
                 "--plot", str(tmp_path / "fig.png")]) == 0
    assert "8 of 8 recordings processed" in capsys.readouterr().out
    assert (tmp_path / "fig.png").read_bytes()[:4] == b"\x89PNG"
    from fitting.data import read_csv

    cal = read_csv(out, min_trials=1)
    assert len(cal) == 8
    with open(tmp_path / "cal.sweeps.csv") as fh:
        sweeps = {r["recording"]: r for r in csv.DictReader(fh)}
    for rel, rec in recs.items():
        row = sweeps[str(root / rel)]
        assert row["status"] == "ok"
        assert float(row["prominence_n"]) == float(np.float32(process(rec).prominence))
        assert row["direction"] == rec.direction
    nc = tmp_path / "cal.nc"
    assert main(["process", str(root), "--labels", str(root / "labels.csv"),
                 "--out", str(nc)]) == 0
    ds = load_campaign(nc)
    assert ds.prominence.shape == (1, 2, 2, 2) and list(ds.condition.values) == ["d2", "none"]
    assert int(ds.valid.sum()) == 8
    med = ds.prominence.median("trial")
    assert bool((med.sel(condition="d2") > med.sel(condition="none")).all())


def test_bad_recordings_are_refused_by_default_or_skipped_and_listed(lab, tmp_path, capsys):
    root, _ = lab
    bad = tmp_path / "in"
    bad.mkdir()
    (bad / "broken.nc").write_bytes(b"not netcdf")
    src = next((root / "npz").iterdir())
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata_json"]))
    meta["schema_version"] = 2
    arrays["metadata_json"] = np.asarray(json.dumps(meta))
    np.savez(bad / "v2.npz", **arrays)
    labels = tmp_path / "labels.csv"
    labels.write_text("recording,condition\nin/broken.nc,d2\nin/v2.npz,none\n")
    out = tmp_path / "cal.csv"
    assert main(["process", str(bad), "--labels", str(labels), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "broken.nc" in err and "schema_version: expected 1, got 2" in err
    assert not out.exists()
    # --on-bad skip: reported by file, listed, but nothing good is left for a campaign
    assert main(["process", str(bad), "--labels", str(labels), "--out", str(out),
                 "--on-bad", "skip"]) == 0
    with open(tmp_path / "cal.sweeps.csv") as fh:
        status = [r["status"] for r in csv.DictReader(fh)]
    assert len(status) == 2 and all(s.startswith("skipped: ") for s in status)


@pytest.mark.parametrize(("labels", "match"), [
    ("recording,depth_mm\n", "no label for the recording"),
    ("recording,depth_mm\nnc/x.nc,2\n", "no label for the recording"),
    ("recording\n", "expected the columns 'recording' and one of"),
    ("recording,depth_mm,condition\n", "expected the columns"),
    ("recording,depth_mm\nnc/a.nc,deep\n", r"line 2, depth_mm: expected a depth"),
    ("recording,condition\nnc/a.nc,d3\n", r"line 2, condition: expected one of"),
])
def test_labels_that_do_not_match_are_refused(lab, tmp_path, capsys, labels, match):
    root, recs = lab
    one = next(p for p in recs if p.endswith(".nc"))
    text = labels.replace("nc/a.nc", one)
    (root / "bad_labels.csv").write_text(text)
    assert main(["process", str(root / one), "--labels", str(root / "bad_labels.csv"),
                 "--out", str(tmp_path / "c.csv")]) == 2
    assert __import__("re").search(match, capsys.readouterr().err)
    assert not (tmp_path / "c.csv").exists()


def test_labels_naming_other_recordings_and_off_campaign_depths(lab, tmp_path, capsys):
    root, recs = lab
    one = next(p for p in recs if p.endswith(".nc"))
    (tmp_path / "l.csv").write_text(f"recording,depth_mm\n{root / one},3\nother.nc,2\n")
    assert main(["process", str(root / one), "--labels", str(tmp_path / "l.csv"),
                 "--out", str(tmp_path / "c.nc")]) == 2
    assert "not among those given: ['other.nc']" in capsys.readouterr().err
    (tmp_path / "l.csv").write_text(f"recording,depth_mm\n{root / one},3\n")
    assert main(["process", str(root / one), "--labels", str(tmp_path / "l.csv"),
                 "--out", str(tmp_path / "c.nc")]) == 2
    assert "depth 3.0 mm" in capsys.readouterr().err and not (tmp_path / "c.nc").exists()
    assert main(["process", str(root / one), "--labels", str(tmp_path / "l.csv"),
                 "--out", str(tmp_path / "c.txt")]) == 2
