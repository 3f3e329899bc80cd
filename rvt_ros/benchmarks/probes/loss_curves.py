"""Does a training run learn like a set of reference runs? Its loss curves against the band that the
reference runs (the same recipe, other seeds or the code before a change) span.

    python -m rvt_ros.benchmarks.probes.loss_curves --runs RUN [RUN ...] --reference REF [REF ...] --out DIR

Each run is an `rvt-ros train --out` folder (its log.jsonl). The curves are smoothed (a centred moving
mean over `--smooth` logged steps, the same for every run); a run is inside the band at a step when its
smoothed loss lies within [min, max] of the references' smoothed losses there; a run that follows the
reference of its own seed sits on the band's edge, so its largest distance outside the band is given
too, in mean band widths. Writes DIR/loss_curves.json (per run and loss) and DIR/loss_curves.png.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

LOSSES = ("total", "translation", "rotation", "gripper", "collision")


def train_rows(run: str | Path) -> list[dict]:
    """The train rows of a run's log.jsonl, in step order."""
    rows = [json.loads(line) for line in (Path(run) / "log.jsonl").read_text().splitlines() if line.strip()]
    return sorted((r for r in rows if r.get("kind") == "train"), key=lambda r: r["step"])


def smoothed(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean over `window` points (shorter at the ends)."""
    if window <= 1:
        return values
    kernel = np.ones(window)
    return np.convolve(values, kernel, "same") / np.convolve(np.ones_like(values), kernel, "same")


def compare(runs: list, reference: list, smooth: int = 5) -> dict:
    """-> {"steps": [...], "band": {loss: (min, max) lists}, "runs": {run: {loss: share inside}}}, on
    the steps every run logged."""
    logs = {str(r): train_rows(r) for r in [*reference, *runs]}
    steps = sorted(set.intersection(*(set(row["step"] for row in rows) for rows in logs.values())))
    if not steps:
        raise ValueError("the runs share no logged step")
    curve = {name: {k: smoothed(np.array([row[k] for row in rows if row["step"] in steps]), smooth) for k in LOSSES}
             for name, rows in logs.items()}
    ref = [curve[str(r)] for r in reference]
    band = {k: (np.min([c[k] for c in ref], axis=0), np.max([c[k] for c in ref], axis=0)) for k in LOSSES}
    inside = {str(r): {k: float(np.mean((curve[str(r)][k] >= band[k][0]) & (curve[str(r)][k] <= band[k][1]))) for k in LOSSES}
              for r in runs}
    # a run that follows a reference of the same seed sits on the band's edge: how far outside, in band widths
    outside = {str(r): {k: float(np.max(np.maximum(0.0, np.maximum(band[k][0] - curve[str(r)][k], curve[str(r)][k] - band[k][1])))
                             / max(float(np.mean(band[k][1] - band[k][0])), 1e-12)) for k in LOSSES} for r in runs}
    return {"steps": steps, "smooth": smooth, "band": {k: [v.tolist() for v in band[k]] for k in LOSSES},
            "curves": {name: {k: v.tolist() for k, v in c.items()} for name, c in curve.items()}, "inside_band": inside,
            "outside_by_band_widths": outside}


def plot(result: dict, runs: list, reference: list, path: Path) -> Path:
    fig = Figure(figsize=(12, 3.2))
    axes = fig.subplots(1, 3)
    steps = np.array(result["steps"])
    for ax, k in zip(axes, ("total", "translation", "rotation")):
        lo, hi = (np.array(v) for v in result["band"][k])
        ax.fill_between(steps, lo, hi, color="0.8", label=f"reference runs ({len(reference)}): min-max")
        for r in runs:
            ax.plot(steps, result["curves"][str(r)][k], label=f"{Path(r).name}: {100 * result['inside_band'][str(r)][k]:.0f} % inside, "
                                                              f"at most {result['outside_by_band_widths'][str(r)][k]:.2f} band widths out")
        ax.set_title(f"{k} loss (moving mean of {result['smooth']} logs)", fontsize=9)
        ax.set_xlabel("step")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, help="training runs to test")
    ap.add_argument("--reference", nargs="+", required=True, help="training runs that span the band")
    ap.add_argument("--smooth", type=int, default=5, help="moving-mean window, in logged steps")
    ap.add_argument("--out", default="loss_curves", help="folder for loss_curves.json and .png")
    args = ap.parse_args(argv)
    result = compare(args.runs, args.reference, args.smooth)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "loss_curves.json").write_text(json.dumps(result, indent=1))
    png = plot(result, args.runs, args.reference, out / "loss_curves.png")
    for run, shares in result["inside_band"].items():
        beyond = result["outside_by_band_widths"][run]
        print(f"{run}: inside the references' band on " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in shares.items()) + " of the logged steps; "
              "at most " + ", ".join(f"{k} {v:.2f}" for k, v in beyond.items()) + " mean band widths outside it")
    print(f"wrote {out / 'loss_curves.json'} and {png}")
    return result


if __name__ == "__main__":
    main()
