"""Aggregates and figures of the evaluation suite, computed from run results only.

:func:`summarize` turns finished runs (``RunKey → result``) into tables: per (setting, row,
fusion) the mean and half-width of the two-sided 95 % Student-t interval over runs of every
metric, and paired differences taken per (house, seed) before averaging:

* ``table5``: ``d_maskAcc_vs_projection_soft`` (same setting and fusion) and, for the noisy
  settings, ``d_maskAcc_vs_clean`` / ``d_ovrAcc_vs_clean`` (same row and fusion);
* ``noise``: ``ratio_maskAcc`` / ``ratio_ovrAcc`` = noisy / clean (same row and fusion);
* ``fusion``: ``d_maskAcc_vs_moving_average`` (same setting and row).

Nothing here re-runs anything: the summary of a folder is a function of its run files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.run_key import RunKey

__all__ = ["METRICS", "figures", "mean_ci", "records", "summarize"]

METRICS: tuple[str, ...] = ("maskAcc", "ovrAcc", "IoU", "coverage", "ECE", "NLL", "ovrAcc_labelled")
_PCT = ("maskAcc", "ovrAcc", "IoU", "coverage", "ovrAcc_labelled")


def mean_ci(values: Sequence[float]) -> tuple[float, float, int]:
    """(mean, half-width of the 95 % t-interval, n) of the finite ``values`` (NaN width for
    one value, NaN mean for none)."""
    from scipy import stats

    v = np.asarray([x for x in values if math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan"), 0
    if v.size == 1:
        return float(v[0]), float("nan"), 1
    half = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return float(v.mean()), half, int(v.size)


def records(runs: Mapping[RunKey, dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat record per (run, row, fusion): key fields, the metrics, ``ate`` and ``steps``."""
    out = []
    for key in sorted(runs):
        res = runs[key]
        for r in res["results"]:
            rec = {**key.as_dict(), "row": r["row"], "fusion": r["fusion"]}
            rec.update({m: float(r[m]) for m in METRICS if m in r})
            rec["ate"] = float(res.get("ate", float("nan")))
            rec["steps"] = int(res.get("steps", 0))
            out.append(rec)
    return out


def summarize(
    name: str,
    config: Mapping[str, Any],
    runs: Mapping[RunKey, dict[str, Any]],
    settings: Sequence[str] = (),
    describe: Callable[[str], Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """``{"tables": {name: [row dicts]}, "markdown": str}`` (module docstring); ``settings``
    in the experiment's order (tables follow it), ``describe`` a setting name's parameters
    (the noise sweep's component, multiplier, controller …) added to its rows."""
    recs = records(runs)
    order = {s: i for i, s in enumerate(settings)}
    rows_order = {r: i for i, r in enumerate(config["rows"])}
    fus_order = {f: i for i, f in enumerate(config["fusions"])}
    by: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in recs:
        by.setdefault((r["setting"], r["row"], r["fusion"]), []).append(r)
    index = {(r["setting"], r["row"], r["fusion"], r["house"], r["seed"]): r for r in recs}
    table = []
    for s, row, f in sorted(
        by,
        key=lambda k: (order.get(k[0], 1 << 30), rows_order.get(k[1], 99), fus_order.get(k[2], 99)),
    ):
        mine = by[(s, row, f)]
        t: dict[str, Any] = {"setting": s, "row": row, "fusion": f, "runs": len(mine)}
        if describe is not None:
            t.update(describe(s))
        for m in (*METRICS, "ate"):
            mean, ci, _ = mean_ci([x.get(m, float("nan")) for x in mine])
            t[m], t[f"{m}_ci"] = mean, ci
        pairs: list[tuple[str, str, tuple[str, str, str], str]] = []
        if name == "table5":
            if row != "projection_soft":
                pairs.append(
                    ("d_maskAcc_vs_projection_soft", "maskAcc", (s, "projection_soft", f), "d")
                )
            if s != "clean":
                pairs.append(("d_maskAcc_vs_clean", "maskAcc", ("clean", row, f), "d"))
                pairs.append(("d_ovrAcc_vs_clean", "ovrAcc", ("clean", row, f), "d"))
        elif name == "noise" and s != "clean":
            pairs.append(("ratio_maskAcc", "maskAcc", ("clean", row, f), "r"))
            pairs.append(("ratio_ovrAcc", "ovrAcc", ("clean", row, f), "r"))
        elif name == "fusion" and f != "moving_average":
            pairs.append(
                ("d_maskAcc_vs_moving_average", "maskAcc", (s, row, "moving_average"), "d")
            )
        for col, metric, ref, op in pairs:
            vals = []
            for x in mine:
                other = index.get((*ref, x["house"], x["seed"]))
                if other is None:
                    continue
                a, b = float(x[metric]), float(other[metric])
                vals.append(a - b if op == "d" else (a / b if b > 0 else float("nan")))
            mean, ci, n = mean_ci(vals)
            t[col], t[f"{col}_ci"], t[f"{col}_n"] = mean, ci, n
        table.append(t)
    md = markdown(name, table)
    compact = compact_markdown(name, table)
    return {"tables": {name: table}, "markdown": md + ("\n\n" + compact if compact else "")}


def _cell(t: Mapping[str, Any], m: str) -> str:
    v, ci = t.get(m, float("nan")), t.get(f"{m}_ci", float("nan"))
    if v is None or not math.isfinite(v):
        return "—"
    scale = 100.0 if m in _PCT or m.startswith("d_") else 1.0
    digits = 1 if scale == 100.0 else (3 if m.startswith("ratio") or m in ("ECE", "ate") else 2)
    sign = "+" if m.startswith("d_") else ""
    txt = f"{scale * v:{sign}.{digits}f}"
    if ci is not None and math.isfinite(ci):
        txt += f" ± {scale * ci:.{digits}f}"
    return txt


def markdown(name: str, table: Sequence[Mapping[str, Any]]) -> str:
    """The experiment's Markdown table (percent for accuracies and differences)."""
    cols: list[tuple[str, str]] = [
        ("maskAcc", "maskAcc %"),
        ("ovrAcc", "ovrAcc %"),
        ("IoU", "mIoU %"),
        ("coverage", "coverage %"),
    ]
    if name == "table5":
        cols += [
            ("d_maskAcc_vs_projection_soft", "Δ maskAcc vs projection_soft"),
            ("d_maskAcc_vs_clean", "Δ maskAcc vs clean"),
        ]
    elif name == "noise":
        cols += [
            ("ratio_maskAcc", "maskAcc noisy/clean"),
            ("ratio_ovrAcc", "ovrAcc noisy/clean"),
            ("ate", "ATE m"),
        ]
    else:
        cols += [
            ("ECE", "ECE"),
            ("NLL", "NLL"),
            ("d_maskAcc_vs_moving_average", "Δ maskAcc vs moving_average"),
        ]
    head = ["setting", "row", "fusion", "runs", *[c[1] for c in cols]]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for t in table:
        cells = [str(t["setting"]), str(t["row"]), str(t["fusion"]), str(t["runs"])]
        cells += [_cell(t, m) for m, _ in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _get(table: Sequence[Mapping[str, Any]], **match: Any) -> Mapping[str, Any]:
    for t in table:
        if all(t.get(k) == v for k, v in match.items()):
            return t
    return {}


def compact_markdown(name: str, table: Sequence[Mapping[str, Any]]) -> str:
    """A one-line-per-(row, fusion) view: ``table5`` clean / paired / free side by side;
    ``fusion`` both settings side by side; ``noise`` one line per (component, multiplier,
    controller) with the maskAcc ratio per localisation × drive."""
    if name == "table5":
        head = [
            "row",
            "fusion",
            "clean maskAcc",
            "clean ovrAcc",
            "clean mIoU",
            "paired maskAcc",
            "paired ovrAcc",
            "free maskAcc",
            "free ovrAcc",
            "Δ maskAcc paired − clean",
            "Δ maskAcc free − clean",
        ]
        keys = list(dict.fromkeys((t["row"], t["fusion"]) for t in table))
        lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for row, f in keys:
            c, pr, fr = (
                _get(table, setting=s, row=row, fusion=f)
                for s in ("clean", "noisy_paired", "noisy_free")
            )
            cells = [
                row,
                f,
                _cell(c, "maskAcc"),
                _cell(c, "ovrAcc"),
                _cell(c, "IoU"),
                _cell(pr, "maskAcc"),
                _cell(pr, "ovrAcc"),
                _cell(fr, "maskAcc"),
                _cell(fr, "ovrAcc"),
                _cell(pr, "d_maskAcc_vs_clean"),
                _cell(fr, "d_maskAcc_vs_clean"),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)
    if name == "fusion":
        head = [
            "row",
            "fusion",
            "maskAcc",
            "ECE",
            "NLL",
            "Δ vs moving_average",
            "flipping: maskAcc",
            "flipping: ECE",
            "flipping: NLL",
            "flipping: Δ vs moving_average",
        ]
        keys = list(dict.fromkeys((t["row"], t["fusion"]) for t in table))
        lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for row, f in keys:
            a = _get(table, setting="classifier", row=row, fusion=f)
            b = _get(table, setting="flipping", row=row, fusion=f)
            cells = [row, f]
            for t in (a, b):
                cells += [
                    _cell(t, "maskAcc"),
                    _cell(t, "ECE"),
                    _cell(t, "NLL"),
                    _cell(t, "d_maskAcc_vs_moving_average"),
                ]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)
    noisy = [t for t in table if t["setting"] != "clean"]
    if not noisy:
        return ""
    row, f = noisy[0]["row"], noisy[0]["fusion"]
    cols = list(dict.fromkeys((t["localization"], t["drive"]) for t in noisy))
    head = ["component", "×", "controller", *[f"{loc} {d}" for loc, d in cols]]
    lines = [
        f"maskAcc noisy/clean ({row}, {f}; mean ± 95 % interval over runs):",
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    for comp, m, ctrl in dict.fromkeys(
        (t["component"], t["multiplier"], t["controller"]) for t in noisy
    ):
        cells = [comp, f"{m:g}", ctrl]
        for loc, d in cols:
            t = _get(
                table,
                component=comp,
                multiplier=m,
                controller=ctrl,
                localization=loc,
                drive=d,
                row=row,
                fusion=f,
            )
            cells.append(_cell(t, "ratio_maskAcc"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ figures
def figures(
    name: str,
    config: Mapping[str, Any],
    folder: Path,
    runs: Mapping[RunKey, dict[str, Any]],
    summary: Mapping[str, Any],
) -> list[Path]:
    """PNGs under ``folder/figures``: calibration curves (reliability pooled over runs) per
    setting; maps side by side (first run holding label grids); for ``noise``, accuracy vs
    multiplier per localisation mode."""
    from semreg.viz.report import _plt, _savefig

    plt = _plt()
    out_dir = folder / "figures"
    out_dir.mkdir(exist_ok=True)
    paths: list[Path] = []
    # calibration: counts summed over runs, confidence/accuracy weighted by count
    settings = list(dict.fromkeys(k.setting for k in sorted(runs)))
    for s in settings[:6]:
        pooled: dict[str, np.ndarray] = {}
        for key, res in runs.items():
            if key.setting != s:
                continue
            for r in res["results"]:
                rel = r.get("reliability")
                if not rel:
                    continue
                c = np.asarray(rel["count"], dtype=np.float64)
                conf = np.nan_to_num(np.asarray(rel["confidence"], dtype=np.float64))
                acc = np.nan_to_num(np.asarray(rel["accuracy"], dtype=np.float64))
                k = f"{r['row']}@{r['fusion']}"
                cur = pooled.setdefault(k, np.zeros((3, c.size)))
                cur += np.stack([c, c * conf, c * acc])
        if not pooled:
            continue
        fig, ax = plt.subplots(figsize=(5.5, 5), constrained_layout=True)
        ax.plot([0, 1], [0, 1], "k:", lw=1, label="perfect calibration")
        for k, (c, cs, a) in pooled.items():
            ok = c > 0
            ax.plot(cs[ok] / c[ok], a[ok] / c[ok], marker="o", ms=3, label=k)
        ax.set(xlabel="confidence", ylabel="accuracy", xlim=(0, 1), ylim=(0, 1), title=s)
        ax.legend(fontsize=6)
        paths.append(_savefig(fig, out_dir / f"calibration_{s}.png"))
    npzs = sorted((folder / "runs").glob("*.maps.npz"))
    if npzs:
        paths.append(_maps_figure(npzs[0], out_dir / "maps.png"))
    if name == "noise":
        paths += _noise_figures(summary["tables"]["noise"], config, out_dir)
    return paths


def _maps_figure(npz: Path, path: Path) -> Path:
    from semreg._io import load_npz_checked
    from semreg.labels import LABEL_COLORS, NO_LABEL_COLOR
    from semreg.viz.report import _plt, _savefig, crop_box

    plt = _plt()
    d = load_npz_checked(npz)
    gt = d.pop("_gt")
    names = sorted(d)
    box = crop_box(gt >= 0)

    def color(lab: np.ndarray) -> np.ndarray:
        img = np.empty((*lab.shape, 3), np.uint8)
        img[:] = NO_LABEL_COLOR
        ok = lab >= 0
        img[ok] = LABEL_COLORS[lab[ok].astype(np.int64)]
        return img

    n = len(names) + 1
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (title, lab) in zip(
        axes.ravel(), [("ground truth", gt), *[(k, d[k]) for k in names]], strict=False
    ):
        ax.imshow(color(lab[box]), interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(npz.name.removesuffix(".maps.npz"), fontsize=9)
    return _savefig(fig, path)


def _noise_figures(
    table: Sequence[Mapping[str, Any]], config: Mapping[str, Any], out_dir: Path
) -> list[Path]:
    from semreg.viz.report import _plt, _savefig

    plt = _plt()
    row, fusion = config["rows"][0], config["fusions"][0]
    clean = [
        t for t in table if t["setting"] == "clean" and t["row"] == row and t["fusion"] == fusion
    ]
    base = clean[0]["maskAcc"] if clean else float("nan")
    paths = []
    for drive in config["drives"]:
        comps = config["components"]
        fig, axes = plt.subplots(1, len(comps), figsize=(3.6 * len(comps), 3.4), squeeze=False)
        for ax, comp in zip(axes[0], comps, strict=True):
            for loc in config["localizations"]:
                pts = sorted(
                    (t["multiplier"], t["maskAcc"])
                    for t in table
                    if t["setting"] != "clean"
                    and t["component"] == comp
                    and t["localization"] == loc
                    and t["drive"] == drive
                    and t["controller"] == config["controllers"][0]
                    and t["row"] == row
                    and t["fusion"] == fusion
                )
                if pts:
                    xs, ys = zip(*([(0.0, base), *pts]), strict=True)
                    ax.plot(xs, [100 * y for y in ys], marker="o", label=loc)
            ax.set(title=f"{comp} ({drive})", xlabel="noise multiplier", ylabel="maskAcc %")
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(_savefig(fig, out_dir / f"noise_{drive}.png"))
    return paths
