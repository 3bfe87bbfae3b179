"""``pixviz compare``: the paper's comparisons on one scene, one row per selection strategy.

The network runs once per test image; every strategy reuses the same outputs, so the rows differ only in
which correspondences go to PnP. Each query goes through every strategy before the next (the times side by side).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from pixviz.core.strategies import DENSE, HIGH, LOW, PIXSELECT, SIFT, TABLE, aligns, of_family
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import LocalizeConfig, open_localizer, result_rows
from pixviz.runs.metrics import summarize
from pixviz.runs.results import write_results
from pixviz.util import progress

DEFAULT_SETS = ",".join(of_family("heatmap")) + "[," + ",".join(
    n for n in of_family("classical", "matched") if not TABLE[n].ablation) + " when the scene has a mapping database][," + ",".join(
    of_family("backbone")) + " on a pretrained backbone]"
# The paper's orderings, as (a, b): "a localizes at least as accurately as b" (SPEC.md, the method).
CLAIMS: tuple[tuple[str, str], ...] = ((HIGH, LOW), (PIXSELECT, DENSE))


def paired_claim(t_a: np.ndarray, t_b: np.ndarray, *, resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Compare two strategies' translation errors on the same queries (paired: index k is one query for both).

    Returns:
        ``median_a``, ``median_b``, ``share_a_better`` (queries where a's error is smaller; ties count half), and
        ``diff_ci95``: a paired-bootstrap 95% interval of ``median(t_a) - median(t_b)`` over the queries;
        ``verdict`` is ``"a better"`` or ``"b better"`` when that interval excludes 0, else ``"no difference"``
        (``"undetermined"`` when failures make the medians infinite).
    """
    t_a, t_b = np.asarray(t_a, float), np.asarray(t_b, float)
    if t_a.shape != t_b.shape or t_a.ndim != 1 or not len(t_a):
        raise ValueError("paired_claim needs two equally long, non-empty error lists")
    idx = np.random.default_rng(seed).integers(0, len(t_a), size=(resamples, len(t_a)))
    with np.errstate(invalid="ignore"):
        diffs = np.median(t_a[idx], axis=1) - np.median(t_b[idx], axis=1)
        lo, hi = np.percentile(diffs, [2.5, 97.5]) if np.isfinite(diffs).all() else (np.nan, np.nan)
    wins = np.mean((t_a < t_b) + 0.5 * (t_a == t_b))
    verdict = ("undetermined" if not np.isfinite([lo, hi]).all() else
               "a better" if hi < 0 else "b better" if lo > 0 else "no difference")
    return {"median_a": float(np.median(t_a)), "median_b": float(np.median(t_b)), "share_a_better": float(wins),
            "diff_ci95": [float(lo), float(hi)], "verdict": verdict}


def main(conf: LocalizeConfig, scene_dir: Path, ckpt: Path, *, sets: list[str] | None = None,
         out: Path | None = None) -> dict[str, Any]:
    """Localize the test split once per strategy in ``sets`` (default: all, ``sift`` when the scene is mapped).

    Returns:
        ``{"scene": ..., "strategies": {name: eval summary}, "memory": ...}``; with ``out``, each strategy's
        results folder is written to ``OUT/<name>/``.
    """
    scene = load_scene(scene_dir)
    return run_compare(open_localizer(scene, ckpt, device=conf.device), conf, ckpt, sets=sets, out=out)


def run_compare(loc, conf: LocalizeConfig, ckpt: Path, *, sets: list[str] | None = None,
                out: Path | None = None) -> dict[str, Any]:
    """:func:`main` on an open :class:`~pixviz.core.localizer.Localizer` (its cached network outputs are reused)."""
    scene = loc.scene
    sets = sets or [s for s in loc.strategies() if not TABLE[s].ablation]  # ablations: by name only
    table: dict[str, Any] = {}
    t_err: dict[str, np.ndarray] = {}
    if any(aligns(dataclasses.replace(conf.select, strategy=name)) for name in sets):
        loc.train_images.load_all(desc="compare: train views")  # not read inside the first aligning set's timings
    by_set = _localize_interleaved(loc, scene.test_names, sets, conf)
    for name, results in by_set.items():
        rows = result_rows(results, scene)
        if out is not None:
            write_results(Path(out) / name, rows)
        table[name] = summarize(rows)
        t_err[name] = np.array([r["t_err"] if r["status"] == "ok" else np.inf for r in rows], float)
        table[name]["median_pnp_ms"] = float(np.median([r.timings["pnp"] for r in results]))
    memory = {"checkpoint_mb": Path(ckpt).stat().st_size / 1e6}
    if SIFT in sets:
        memory["sift_descriptors_mb"] = loc.sift.map.nbytes_uint8 / 1e6
        memory["n_descriptors"] = int(len(loc.sift.map.point_ids_M))
    claims = [{"a": a, "b": b, **paired_claim(t_err[a], t_err[b])} for a, b in CLAIMS if a in t_err and b in t_err]
    return {"scene": str(scene.root), "n_test": len(scene.test_names), "strategies": table, "claims": claims,
            "memory": memory}


def _localize_interleaved(loc, names: list[str], sets: list[str], conf: LocalizeConfig) -> dict[str, list]:
    """Each query through every set in turn (the network's outputs computed once, by the first set that needs
    them): a machine whose speed drifts (1.5x within minutes on the 2-core machine) moves every set's times alike,
    as in `pixviz bench`."""
    sels = {name: dataclasses.replace(conf.select, strategy=name) for name in sets}
    out: dict[str, list] = {name: [] for name in sets}
    with progress.bar(names, desc=f"compare: {', '.join(sets)}", unit="img") as bar:
        for q in bar:
            for name, sel in sels.items():
                out[name].append(loc.localize(q, sel, conf.pnp))
            bar.set_postfix_str(" ".join(f"{name} t={out[name][-1].t_err:.3g}" for name in sels))
    return out


def format_table(result: dict[str, Any]) -> str:
    strategies = result["strategies"]
    first = next(iter(strategies.values()))
    rel = "recall_relative" in first
    # Where the selected keypoints fall: semantic classes (synthetic) or else near-black pixels (templeRing).
    dark = "median_share_dark" in first and "median_share_unreliable" not in first
    share_key, share_col = ("median_share_dark", "dark kps") if dark else ("median_share_unreliable", "bad-class kps")
    err3d = "median_3d_err" in first
    # a query's time (the median of its stages' sum) and its share of `sift`'s (the sets ran interleaved per query)
    ms = {name: s.get("median_ms", {}).get("total") for name, s in strategies.items()}
    base = ms.get(SIFT)
    header = ["strategy", "median t", "median R", *first["recall"].keys(), *(["t/extent", "1pct_5deg"] if rel else []),
              "kps", "inl.ratio", "PnP ms", "ms/query", *(["of sift"] if base else []),
              *(["kp 3D err"] if err3d else []), share_col]
    lines = []
    for name, s in strategies.items():
        t = s["median_t_err"]
        row = [name, "inf" if not np.isfinite(t) else f"{t:.4g}", f"{s['median_r_err_deg']:.3g}",
               *(f"{100 * v:.0f}%" for v in s["recall"].values())]
        if rel:
            row += [f"{s['median_t_err_pct_extent']:.2f}%", f"{100 * s['recall_relative']['1pct_5deg']:.0f}%"]
        share = s.get(share_key)
        row += [f"{s['median_n_keypoints']:.0f}", f"{s['median_inlier_ratio']:.2f}", f"{s['median_pnp_ms']:.2f}",
                "-" if ms[name] is None else f"{ms[name]:.0f}"]
        if base:
            row.append("-" if ms[name] is None else f"{ms[name] / base:.2f}x")
        if err3d:
            row.append("-" if s.get("median_3d_err") is None else f"{s['median_3d_err']:.3g}")
        row.append("-" if share is None else f"{100 * share:.1f}%")
        lines.append(row)
    widths = [max(len(str(x)) for x in col) for col in zip(header, *lines)]
    fmt = lambda r: "  ".join(str(x).rjust(w) if i else str(x).ljust(w) for i, (x, w) in enumerate(zip(r, widths)))  # noqa: E731
    out = [f"{result['scene']}: {result['n_test']} test images", fmt(header), fmt(["-" * w for w in widths])]
    out += [fmt(r) for r in lines]
    mem = result.get("memory", {})
    if mem:
        out.append(f"memory: network checkpoint {mem['checkpoint_mb']:.2f} MB"
                   + (f"; SIFT map {mem['sift_descriptors_mb']:.2f} MB ({mem['n_descriptors']} descriptors, uint8)"
                      if "sift_descriptors_mb" in mem else ""))
    for c in result.get("claims", []):
        lo, hi = c["diff_ci95"]
        said = {"a better": f"{c['a']} better", "b better": f"{c['b']} better"}.get(c["verdict"], c["verdict"])
        out.append(f"{c['a']} vs {c['b']}: median t {c['median_a']:.4g} vs {c['median_b']:.4g}, {c['a']} better on "
                   f"{100 * c['share_a_better']:.0f}% of the queries, difference of medians 95% CI [{lo:.3g}, {hi:.3g}]"
                   f" (paired bootstrap): {said}")
    if first.get("median_share_unreliable_image") is not None:
        out.append(f"(sky/tree/person/car cover {100 * first['median_share_unreliable_image']:.1f}% of the pixels "
                   f"of a median test image)")
    elif first.get("median_share_dark_image") is not None:
        out.append(f"(near-black pixels, max(R, G, B) < 30, cover {100 * first['median_share_dark_image']:.1f}% of a "
                   f"median test image)")
    return "\n".join(out)
