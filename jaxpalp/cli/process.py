"""``jaxpalp process``: a lab's own raw recordings and their labels to a calibration.

::

    jaxpalp process RECORDING_OR_DIR... --labels LABELS.csv --out CAL.csv|CAL.nc
                    [--plot FIG.png] [--on-bad refuse|skip]

RECORDING_OR_DIR: sweep recordings in any of the three formats of
:mod:`jaxpalp.recording` (``.nc``, ``.npz``, a CSV directory with ``metadata.json``), or
folders searched for them (recursively, in name order). LABELS.csv says which condition
each sweep was on: a column ``recording`` (the file or CSV directory, relative to the
labels file's folder) and either ``depth_mm`` (empty: no nodule) or ``condition`` (d2,
d4, d6, d8, none); every recording needs exactly one row and every row a recording.
The direction and stiffness come from each recording's metadata.

Each sweep goes through the signal pipeline (``jaxpalp.signal.process``, via
:func:`hw.calibrate.sweep_features`) with its quality flags (no peak in P3, prominence
clipped at 0 N, tactile saturation, interpolated samples and the NaN fraction).
``--out CAL.csv`` writes the tidy calibration CSV ``jaxpalp fit`` reads
(``direction,stiffness_nm_per_rad,depth_mm,prominence_n``) and, next to it,
``CAL.sweeps.csv``: one row per recording with its features, flags and status;
``--out CAL.nc`` writes a campaign (schema ``jaxpalp.campaign``, depths 2/4/6/8 mm or
none) with per-sweep ``quality``, ``nan_fraction`` and ``recording``. ``--plot`` draws the
prominence distributions per stiffness and condition, one panel per direction (the
``plot`` extra). A recording that cannot be read or processed (another schema version, a
corrupt file, a sweep the pipeline refuses) is reported by file and refuses the whole
run (``--on-bad refuse``, default: exit 2, nothing written) or is skipped (``--on-bad
skip``: listed in the sweeps CSV).
"""

from __future__ import annotations

import csv
import math
import os
import sys
from pathlib import Path

from jaxpalp.jsonio import MAX_FILE_BYTES

HELP = "process a lab's raw recordings + labels into a calibration (CSV or campaign .nc)"

LABEL_COLUMNS = ("recording", "depth_mm", "condition")
SWEEP_COLUMNS = ("recording", "status", "direction", "stiffness_nm_per_rad", "depth_mm",
                 "prominence_n", "t_peak_s", "x_n_mm", "y_n_mm", "peak_width_mm", "quality",
                 "nan_fraction")


def find_recordings(paths) -> list[Path]:
    """The recordings of the arguments: files, CSV directories, or folders searched.

    Raises:
        FileNotFoundError: an argument does not exist.
        ValueError: a file of another type, or a folder without recordings.
    """
    out: list[Path] = []
    for a in paths:
        p = Path(a)
        if not p.exists():
            raise FileNotFoundError(f"{a}: no such recording or folder")
        if p.is_file():
            if p.suffix.lower() not in (".nc", ".npz"):
                raise ValueError(f"{a}: expected a .nc or .npz recording, a CSV directory "
                                 "(with metadata.json) or a folder of them")
            out.append(p)
        elif (p / "metadata.json").is_file():
            out.append(p)
        else:
            found = _search(p)
            if not found:
                raise ValueError(f"{a}: expected recordings (.nc, .npz, CSV directories) in "
                                 "this folder, found none")
            out.extend(found)
    return out


def _search(folder: Path) -> list[Path]:
    found = []
    for q in sorted(folder.iterdir()):
        if q.is_file() and q.suffix.lower() in (".nc", ".npz"):
            found.append(q)
        elif q.is_dir():
            found.extend([q] if (q / "metadata.json").is_file() else _search(q))
    return found


def load_any(path: Path):
    """A recording of any of the three formats (validated by :mod:`jaxpalp.recording`)."""
    from jaxpalp.recording import load_csv_dir, load_netcdf, load_npz

    if path.is_dir():
        return load_csv_dir(path)
    if path.suffix.lower() == ".npz":
        return load_npz(path)
    return load_netcdf(path)


def read_labels(path: str | os.PathLike) -> dict[Path, float]:
    """{resolved recording path: depth (mm), NaN = no nodule} of a labels CSV.

    Raises:
        ValueError: naming the line and column: a missing or unknown column, a bad depth or
            condition, a recording labelled twice.
    """
    from jaxpalp.sim.campaign_io import CONDITION_DEPTHS_MM, CONDITIONS

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such labels file")
    if p.stat().st_size > MAX_FILE_BYTES:
        raise ValueError(f"{p.name}: expected at most {MAX_FILE_BYTES} bytes, got "
                         f"{p.stat().st_size}")
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (csv.Error, UnicodeDecodeError) as e:
        raise ValueError(f"{p.name}: expected a UTF-8 CSV file ({e})") from None
    if not rows:
        raise ValueError(f"{p.name}: expected a header line with 'recording' and 'depth_mm' "
                         "or 'condition'")
    head = [h.strip() for h in rows[0]]
    unknown = [h for h in head if h not in LABEL_COLUMNS]
    if unknown or "recording" not in head or ("depth_mm" in head) == ("condition" in head):
        raise ValueError(f"{p.name}: expected the columns 'recording' and one of 'depth_mm' "
                         f"or 'condition', got {head}")
    col = "depth_mm" if "depth_mm" in head else "condition"
    ir, iv = head.index("recording"), head.index(col)
    out: dict[Path, float] = {}
    for n, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(head):
            raise ValueError(f"{p.name} line {n}: expected {len(head)} fields, got {len(row)}")
        rec, v = row[ir].strip(), row[iv].strip()
        if col == "depth_mm":
            try:
                depth = math.nan if v == "" else float(v)
            except ValueError:
                raise ValueError(f"{p.name} line {n}, depth_mm: expected a depth (mm) or "
                                 f"empty (no nodule), got {v!r}") from None
            if not (math.isnan(depth) and v == "") and not (math.isfinite(depth) and depth > 0):
                raise ValueError(f"{p.name} line {n}, depth_mm: expected a finite depth > 0 "
                                 f"mm or empty, got {v!r}")
        else:
            if v not in CONDITIONS:
                raise ValueError(f"{p.name} line {n}, condition: expected one of "
                                 f"{CONDITIONS}, got {v!r}")
            depth = CONDITION_DEPTHS_MM[CONDITIONS.index(v)]
        key = (p.parent / rec).resolve()
        if key in out:
            raise ValueError(f"{p.name} line {n}, recording: {rec!r} is labelled twice")
        out[key] = depth
    return out


def _match(recordings: list[Path], labels: dict[Path, float], labels_path: str):
    """(recording, depth) pairs; every recording labelled, every label used."""
    name = Path(labels_path).name
    resolved = {r.resolve(): r for r in recordings}
    missing = [str(r) for k, r in resolved.items() if k not in labels]
    if missing:
        raise ValueError(f"{name}: no label for the recording(s) {missing[:5]}"
                         + (f" and {len(missing) - 5} more" if len(missing) > 5 else ""))
    extra = [str(k) for k in labels if k not in resolved]
    if extra:
        raise ValueError(f"{name}: labels name recording(s) not among those given: "
                         f"{[Path(e).name for e in extra[:5]]}")
    return [(r, labels[r.resolve()]) for r in recordings]


def _process_all(pairs, on_bad: str):
    """One row per recording (features, flags, status), and the bad ones."""
    from hw.calibrate import sweep_features
    from jaxpalp.sim.campaign_io import quality_names

    rows, bad = [], []
    for path, depth in pairs:
        row = dict.fromkeys(SWEEP_COLUMNS, "")
        row.update(recording=str(path), depth_mm=depth)
        try:
            rec = load_any(path)
            out = sweep_features(rec)
            if out["error"] is not None:
                raise ValueError(f"the signal pipeline refused it: {out['error']}")
        except (ValueError, OSError) as e:
            bad.append((str(path), str(e)))
            row["status"] = f"skipped: {e}"
            rows.append(row)
            continue
        f = out["features"]
        row.update(status="ok", direction=rec.direction,
                   stiffness_nm_per_rad=round(float(rec.stiffness), 6),
                   prominence_n=f["prominence"], t_peak_s=f["t_peak_s"], x_n_mm=f["x_n_mm"],
                   y_n_mm=f["y_n_mm"], peak_width_mm=f.get("peak_width_mm"),
                   quality="|".join(quality_names(out["quality"])),
                   nan_fraction=out["nan_fraction"], _bits=out["quality"],
                   _tissue=rec.tissue_id, _sim="sim_model" in (rec.extra or {}))
        rows.append(row)
    if bad:
        for f, e in bad:
            print(f"jaxpalp process: bad recording {f}: {e}", file=sys.stderr)
        if on_bad == "refuse":
            raise ValueError(f"--on-bad refuse: {len(bad)} bad recording(s), the first "
                             f"{bad[0][0]}: {bad[0][1]}; nothing written")
    return rows, bad


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return repr(float(v)) if isinstance(v, float) else str(v)


def _write_csv(rows, out: Path) -> Path:
    from fitting.data import CSV_COLUMNS

    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in rows:
            if r["status"] == "ok" and r["prominence_n"] is not None:
                w.writerow([r["direction"], _fmt(r["stiffness_nm_per_rad"]),
                            _fmt(r["depth_mm"]), _fmt(r["prominence_n"])])
    side = out.with_name(out.stem + ".sweeps.csv")
    with open(side, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SWEEP_COLUMNS)
        for r in rows:
            w.writerow([_fmt(r[c]) for c in SWEEP_COLUMNS])
    return side


def _check_campaign_depths(pairs) -> None:
    """Refuse, before processing anything, labels a campaign cannot hold."""
    from jaxpalp.lab.calibration_design import condition_of_depth

    for path, d in pairs:
        if not math.isnan(d) and condition_of_depth(d) is None:
            raise ValueError(f"labels: depth {d} mm of {path} is not a campaign condition "
                             "(2, 4, 6, 8 mm or none); write a .csv instead")


def _campaign(rows):
    """The campaign Dataset of the processed sweeps (depths 2/4/6/8 mm or none)."""
    import numpy as np

    from jaxpalp.grid import DIRECTIONS
    from jaxpalp.lab.calibration_design import condition_of_depth
    from jaxpalp.sim.campaign_io import (
        CONDITIONS,
        DATA_VARS,
        build_campaign,
        quality_bits,
    )

    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        raise ValueError("recordings: expected at least one good recording, got none")
    for r in ok:
        d = r["depth_mm"]
        r["_cond"] = "none" if math.isnan(d) else condition_of_depth(d)
        if r["_cond"] is None:
            raise ValueError(f"labels: depth {d} mm of {r['recording']} is not a campaign "
                             "condition (2, 4, 6, 8 mm or none); write a .csv instead")
    ks = sorted({r["stiffness_nm_per_rad"] for r in ok})
    conds = [c for c in CONDITIONS if any(r["_cond"] == c for r in ok)]
    count: dict = {}
    for r in ok:
        key = (r["direction"], r["stiffness_nm_per_rad"], r["_cond"])
        r["_trial"] = count.get(key, 0)
        count[key] = r["_trial"] + 1
    n_t = max(count.values())
    shape = (len(DIRECTIONS), len(ks), len(conds), n_t)
    data = {v: np.full(shape, np.nan) for v in DATA_VARS}
    data["valid"] = np.zeros(shape, bool)
    extra = {"quality": np.zeros(shape, np.int16), "nan_fraction": np.full(shape, np.nan),
             "sequence": np.full(shape, -1, np.int64), "recording": np.full(shape, "", object),
             "peak_width_mm": np.full(shape, np.nan)}
    names = {"prominence": "prominence_n", "t_peak_s": "t_peak_s", "x_n_mm": "x_n_mm",
             "y_n_mm": "y_n_mm"}
    failed = quality_bits(failed=True)
    for i, r in enumerate(ok):
        idx = (DIRECTIONS.index(r["direction"]), ks.index(r["stiffness_nm_per_rad"]),
               conds.index(r["_cond"]), r["_trial"])
        for v, c in names.items():
            data[v][idx] = np.nan if r[c] is None else float(r[c])
        data["valid"][idx] = bool(np.isfinite(data["prominence"][idx])
                                  and not r["_bits"] & failed)
        extra["quality"][idx] = r["_bits"]
        extra["nan_fraction"][idx] = r["nan_fraction"]
        extra["sequence"][idx] = i
        extra["recording"][idx] = r["recording"]
        w = r.get("peak_width_mm")
        extra["peak_width_mm"][idx] = np.nan if w is None else float(w)
    extra["recording"] = extra["recording"].astype(str)
    tissues = sorted({r["_tissue"] for r in ok})
    attrs = {"tissue": tissues[0] if len(tissues) == 1 else "mixed: " + ", ".join(tissues),
             "synthetic": int(all(r["_sim"] for r in ok)), "seed": 0, "n_raw_kept": len(ok),
             "source": "jaxpalp process"}
    ds = build_campaign(data, stiffnesses=ks, conditions=conds,
                        shift_mm=np.full((len(DIRECTIONS), n_t), np.nan),
                        site_y_mm=np.full((len(conds), n_t), np.nan), attrs=attrs, extra=extra)
    present = [d for d in DIRECTIONS if any(r["direction"] == d for r in ok)]
    return ds.sel(direction=present) if len(present) < len(DIRECTIONS) else ds


def plot_distributions(rows, path: str) -> None:
    """One page: per direction, the prominence distribution (box) of each condition at
    each stiffness (the paper's Figs. 6 / 11)."""
    from jaxpalp.extras import import_extra

    mpl = import_extra("matplotlib", "plot")
    mpl.use("Agg")
    plt = import_extra("matplotlib.pyplot", "plot")
    ok = [r for r in rows if r["status"] == "ok" and r["prominence_n"] is not None]
    dirs = [d for d in ("lateral", "longitudinal") if any(r["direction"] == d for r in ok)]
    labels = sorted({(math.inf if math.isnan(r["depth_mm"]) else r["depth_mm"]) for r in ok})
    fig, axes = plt.subplots(len(dirs), 1, figsize=(8.27, 11.69 / 2 * len(dirs)),
                             squeeze=False)
    for ax, d in zip(axes[:, 0], dirs, strict=True):
        ks = sorted({r["stiffness_nm_per_rad"] for r in ok if r["direction"] == d})
        width = 0.8 / max(len(labels), 1)
        for j, depth in enumerate(labels):
            vals, pos = [], []
            for i, k in enumerate(ks):
                v = [r["prominence_n"] for r in ok if r["direction"] == d
                     and r["stiffness_nm_per_rad"] == k
                     and (math.isnan(r["depth_mm"]) if math.isinf(depth)
                          else r["depth_mm"] == depth)]
                if v:
                    vals.append(v)
                    pos.append(i - 0.4 + width * (j + 0.5))
            if vals:
                b = ax.boxplot(vals, positions=pos, widths=width * 0.9, patch_artist=True,
                               manage_ticks=False)
                color = plt.cm.viridis(j / max(len(labels) - 1, 1))
                for patch in b["boxes"]:
                    patch.set_facecolor(color)
                ax.plot([], [], "s", color=color,
                        label="no nodule" if math.isinf(depth) else f"{depth:g} mm")
        ax.set_xticks(range(len(ks)), [f"{k:g}" for k in ks], rotation=45)
        ax.set_xlabel("stiffness (Nm/rad)")
        ax.set_ylabel("prominence (N)")
        ax.set_title(f"{d} sweeps")
        ax.legend(fontsize="small", ncols=3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args) -> int:
    """Find, label, process, write; exit 0 (2 on bad input, nothing written)."""
    out = Path(args.out)
    if out.suffix.lower() not in (".csv", ".nc"):
        raise ValueError(f"--out: expected a .csv or .nc file, got {args.out!r}")
    recordings = find_recordings(args.recordings)
    pairs = _match(recordings, read_labels(args.labels), args.labels)
    if out.suffix.lower() == ".nc":
        _check_campaign_depths(pairs)
    rows, bad = _process_all(pairs, args.on_bad)
    ds = _campaign(rows) if out.suffix.lower() == ".nc" else None
    if args.plot:
        plot_distributions(rows, args.plot)
    if ds is not None:
        from jaxpalp.sim.campaign_io import save_campaign

        save_campaign(ds, out)
        written = f"{out}"
    else:
        side = _write_csv(rows, out)
        written = f"{out} and {side}"
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_flag = sum(bool(r.get("quality")) for r in rows if r["status"] == "ok")
    print(f"jaxpalp process: {n_ok} of {len(rows)} recordings processed ({n_flag} with a "
          f"quality flag, {len(bad)} skipped) -> {written}"
          + (f", {args.plot}" if args.plot else ""))
    return 0


def add_arguments(p) -> None:
    """The ``process`` options."""
    p.description = __doc__.splitlines()[0]
    p.add_argument("recordings", nargs="+", metavar="RECORDING_OR_DIR",
                   help="recordings (.nc, .npz, CSV directories) or folders of them")
    p.add_argument("--labels", required=True, metavar="LABELS.csv",
                   help="columns recording and depth_mm (empty: no nodule) or condition")
    p.add_argument("--out", required=True, metavar="CAL.csv|CAL.nc",
                   help="tidy calibration CSV (+ CAL.sweeps.csv) or campaign netCDF")
    p.add_argument("--plot", default=None, metavar="FIG.png",
                   help="the prominence distributions per stiffness and condition (PNG)")
    p.add_argument("--on-bad", choices=("refuse", "skip"), default="refuse",
                   help="a recording that cannot be read or processed: refuse the run "
                        "(default: exit 2, nothing written) or skip it (reported by file "
                        "and listed in the sweeps CSV)")
