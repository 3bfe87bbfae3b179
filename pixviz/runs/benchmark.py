"""``pixviz bench``: the performance figures, measured side by side in one run.

- ``pnp_ms``: PnP-RANSAC per backend at 100, 200, 600 and 4800 correspondences with 30% outliers.
- ``network_ms``: forward time per network config at 240 and 480 px input height (random weights: the
  time does not depend on them).
- ``localize_ms_per_query``: end to end (network, selection, PnP, and the evaluation against GT) on a scene's
  test images with a checkpoint; ``query_ms``: a query alone (decode, network, selection, PnP, the cells aligned
  to the train views, PnP again); ``query_ms_unaligned``: the same without the alignment.
- ``reselect_ms``: the viewer's re-selection: a new threshold on cached network outputs (selection + PnP).

The figures that matter are ratios within one run (dense-4800 PnP over 200-selected PnP: the paper reports
14-15x). A benchmark is not a test: tests check correctness, never seconds.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from pixviz.core.pnp import BACKENDS, PnPConfig, solve
from pixviz.core.strategies import DENSE, GUIDED, KEYPOINT_PX, SIFT, XFEAT
from pixviz.data.geometry import Pose, unproject
from pixviz.data.scene import load_scene
from pixviz.util import progress

_logger = logging.getLogger(__name__)

PNP_COUNTS = (100, 200, 600, 4800)
NETWORK_HEIGHTS = (240, 480)


def _timeit(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def synthetic_correspondences(n: int, *, outliers: float = 0.3, noise_px: float = 0.5, seed: int = 0):
    """``n`` 2D-3D correspondences of a 640x480 camera looking at a depth-varying scene, a share of them wrong."""
    rng = np.random.default_rng(seed)
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[525, 525, 320, 240])
    pose = Pose.look_at([0.5, -0.3, 0.0], [0, 0, 8.0], up=(0, -1, 0))
    uv = rng.uniform([0, 0], [640, 480], (n, 2))
    xyz = unproject(cam, pose, uv, rng.uniform(4, 12, n))
    uv_noisy = uv + rng.normal(0, noise_px, uv.shape)
    bad = rng.random(n) < outliers
    xyz[bad] = rng.uniform(xyz.min(0), xyz.max(0), (bad.sum(), 3))
    return uv_noisy, xyz, cam


def bench_pnp(repeats: int) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    jobs = [(b, n) for b in BACKENDS for n in PNP_COUNTS]
    for backend, n in progress.bar(jobs, desc="bench: PnP", unit="case"):
        uv, xyz, cam = synthetic_correspondences(n)
        conf = PnPConfig(backend=backend, reproj_threshold=KEYPOINT_PX)
        res = solve(uv, xyz, cam, conf)
        if not res.ok:
            _logger.warning("PnP %s at %d failed: %s", backend, n, res.status)
        out.setdefault(backend, {})[str(n)] = _timeit(functools.partial(solve, uv, xyz, cam, conf), repeats)
    return out


def bench_network(repeats: int, device: str, networks: list[str] | None = None) -> dict[str, Any]:
    """Forward times of the network configs ``networks`` (default: every config in ``CONFIGS``)."""
    import torch  # lazy: torch costs 2.4 s at import (measured)

    from pixviz.core.network import (  # lazy: pixviz.core.network costs 2.6 s at import (measured)
        CONFIGS,
        build_model,
        count_parameters,
    )

    out: dict[str, Any] = {}
    jobs = [(c, h) for c in (CONFIGS if networks is None else networks) for h in NETWORK_HEIGHTS]
    for name, height in progress.bar(jobs, desc="bench: network", unit="case"):
        model = build_model(name).to(device).eval()
        width = height * 4 // 3
        x = torch.rand(1, 3, height, width, device=device)

        def fwd(model=model, x=x):
            with torch.inference_mode():
                model(x)
            if device.startswith("cuda"):
                torch.cuda.synchronize()

        entry = out.setdefault(name, {"params": count_parameters(model)})
        entry[str(height)] = _timeit(fwd, repeats if name != "paper" else max(2, repeats // 5))
    return out


def bench_localize(scene_dir: Path, ckpt: Path, device: str, max_queries: int) -> dict[str, Any]:
    from pixviz.core.localizer import (
        localize_prediction,  # lazy: pixviz.core.localizer costs 655 ms at import (measured)
    )
    from pixviz.core.result import QueryGT  # lazy: with the localizer's imports
    from pixviz.core.selection import SelectConfig  # lazy: pixviz.core.selection costs 598 ms at import (measured)
    from pixviz.runs.localize_split import (
        open_localizer,  # lazy: pixviz.runs.localize_split costs 3.1 s at import (measured)
    )

    scene = load_scene(scene_dir)
    loc = open_localizer(scene, ckpt, device=device)
    names = scene.test_names[:max_queries]
    sel, pnp = SelectConfig(), PnPConfig()
    loc.prediction(names[0])  # warm-up
    loc.train_images.load_all(desc="bench: train views")  # before the timings (and the matching's alignment)
    loc._cache.clear()
    total, reselect, network, dense_pnp, sel_pnp, query, query_unaligned = [], [], [], [], [], [], []
    for name in progress.bar(names, desc="bench: localize", unit="img"):
        t0 = time.perf_counter()
        r = loc.localize(name, sel, pnp)
        total.append((time.perf_counter() - t0) * 1e3)
        network.append(r.timings["network"])
        sel_pnp.append(r.timings["pnp"])
        pred = loc.prediction(name)
        cam, gt = scene.camera(name), loc.ground_truth(name)
        other = dataclasses.replace(sel, threshold=sel.threshold * 0.8)
        reselect.append(_timeit(functools.partial(localize_prediction, pred, cam, other, pnp, gt=None), 3, warmup=0))
        d = localize_prediction(pred, cam, dataclasses.replace(sel, strategy=DENSE), pnp, gt=gt)
        dense_pnp.append(d.timings["pnp"])
        # What a user's query costs: decode the image, the network, selection (and the head on the selected cells
        # where the network has one), PnP. `localize_ms_per_query` adds the evaluation (GT depth, semantics).
        t0 = time.perf_counter()
        from pixviz.core.inference import predict  # lazy: pixviz.core.inference costs 2.5 s at import (measured)

        rgb = scene.load_rgb(name)
        first = localize_prediction(predict(loc.model, rgb, device=loc.device), cam, sel, pnp)
        query_unaligned.append((time.perf_counter() - t0) * 1e3)
        if first.pose is not None:  # the cells found in the train views (pixviz.core.cell_align), PnP again
            loc.cells_aligned(name, sel, pnp, first, gt=QueryGT(rgb_HW3=rgb))  # (no GT to evaluate against)
        query.append((time.perf_counter() - t0) * 1e3)
    matching = bench_matching(loc, names)
    return {
        "scene": str(scene_dir), "checkpoint": str(ckpt), "n_queries": len(names), "matching": matching,
        "localize_ms_per_query": float(np.median(total)),
        "query_ms": float(np.median(query)),
        "query_ms_unaligned": float(np.median(query_unaligned)),
        "network_ms_per_query": float(np.median(network)),
        "reselect_ms": float(np.median(reselect)),
        "pnp_ms_pixselect": float(np.median(sel_pnp)),
        "pnp_ms_dense": float(np.median(dense_pnp)),
    }


# The matching strategies side by side: COLMAP's extraction as the map (the anchor), OpenCV's, guided on either's
# features, and XFeat's alone.
MATCHING = {SIFT: {"strategy": SIFT}, "sift_opencv": {"strategy": SIFT, "sift_extractor": "opencv"},
            GUIDED: {"strategy": GUIDED}, "guided_xfeat": {"strategy": GUIDED, "guided_features": "xfeat"},
            XFEAT: {"strategy": XFEAT}}


def bench_matching(loc, names: list[str]) -> dict[str, Any] | None:
    """Per query, each matching strategy in turn from nothing cached (its own network pass and extraction), so that
    the machine's drift (2x within an hour on the 2-core machine) hits all alike; None without a mapping database."""
    from pixviz.core.selection import SelectConfig  # lazy: pixviz.core.selection costs 474 ms at import (measured)

    sets = {k: SelectConfig(**v) for k, v in MATCHING.items() if v["strategy"] in loc.strategies()}
    if SIFT not in sets:
        return None
    pnp = PnPConfig()
    for sel in sets.values():  # warm-up: the map's descriptors, FLANN, the candidate index, the automatic radius
        loc.localize(names[0], sel, pnp)
    rows: dict[str, list] = {k: [] for k in sets}
    for name in progress.bar(names, desc="bench: matching", unit="img"):
        for label, sel in sets.items():
            loc.clear_caches()
            r = loc.localize(name, sel, pnp)
            rows[label].append(r)
    out = {}
    for label, rs in rows.items():
        stages = sorted({k for r in rs for k in r.timings})
        out[label] = {"median_t_err": float(np.median([r.t_err for r in rs])),
                      "median_matches": float(np.median([r.n_keypoints for r in rs])),
                      "median_ms": {k: float(np.median([r.timings.get(k, 0.0) for r in rs])) for k in stages}}
    return out


def main(*, scene: Path | None = None, ckpt: Path | None = None, device: str = "auto", repeats: int = 20,
         max_queries: int = 20, networks: list[str] | None = None) -> dict[str, Any]:
    """Run every benchmark and return the figures (SPEC.md's ``bench --json``); ``networks``: the configs
    whose forward time is measured (default: all)."""
    import torch  # lazy: torch costs 2.2 s at import (measured)

    from pixviz.core.inference import resolve_device  # lazy: pixviz.core.inference costs 2.2 s at import (measured)

    device = str(resolve_device(device))
    out: dict[str, Any] = {
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
                    "device": device, "torch": torch.__version__},
        "pnp_ms": bench_pnp(repeats),
    }
    out["pnp_ratio_4800_over_200"] = {b: v["4800"] / v["200"] for b, v in out["pnp_ms"].items()}
    out["network_ms"] = bench_network(max(3, repeats // 4), device, networks)
    if scene is not None and ckpt is not None:
        loc = bench_localize(scene, ckpt, device, max_queries)
        out["localize"] = loc
        out["localize_ms_per_query"] = loc["localize_ms_per_query"]
        out["reselect_ms"] = loc["reselect_ms"]
    else:
        out["localize_ms_per_query"] = None
        out["reselect_ms"] = None
        out["localize"] = "skipped: give --scene and --ckpt (make bench uses the embedded default)"
    return out


def format_report(b: dict[str, Any]) -> str:
    m = b["machine"]
    lines = [f"machine: {m['cpu']}, {m['threads']} torch threads, device {m['device']}, torch {m['torch']}", "",
             "PnP-RANSAC ms (30% outliers)   " + "".join(f"{n:>9}" for n in PNP_COUNTS) + "   4800/200"]
    for backend, row in b["pnp_ms"].items():
        lines.append(f"  {backend:<29}" + "".join(f"{row[str(n)]:9.2f}" for n in PNP_COUNTS)
                     + f"   {b['pnp_ratio_4800_over_200'][backend]:6.1f}x")
    lines += ["", "network forward ms            params" + "".join(f"{h:>9}px" for h in NETWORK_HEIGHTS)]
    for name, row in b["network_ms"].items():
        lines.append(f"  {name:<22}{row['params']:>12,}" + "".join(f"{row[str(h)]:11.1f}" for h in NETWORK_HEIGHTS))
    loc = b["localize"]
    lines.append("")
    if isinstance(loc, dict):
        lines += [f"localize ({loc['n_queries']} queries of {loc['scene']}):",
                  f"  end to end {loc['localize_ms_per_query']:.1f} ms/query (network {loc['network_ms_per_query']:.1f}), "
                  f"with the evaluation",
                  f"  a query alone (decode, network, selection, PnP, the cells aligned, PnP) {loc['query_ms']:.1f} ms: "
                  f"{1000 / loc['query_ms']:.1f} queries/s",
                  f"  the same without the cells aligned {loc['query_ms_unaligned']:.1f} ms: "
                  f"{1000 / loc['query_ms_unaligned']:.1f} queries/s",
                  f"  re-selection on cached outputs {loc['reselect_ms']:.2f} ms",
                  f"  PnP: pixselect {loc['pnp_ms_pixselect']:.2f} ms, dense {loc['pnp_ms_dense']:.2f} ms "
                  f"({loc['pnp_ms_dense'] / max(loc['pnp_ms_pixselect'], 1e-9):.1f}x)"]
        lines += _matching_lines(loc.get("matching"))
    else:
        lines.append(f"localize: {loc}")
    return "\n".join(lines)


def _matching_lines(m: dict[str, Any] | None) -> list[str]:
    from pixviz.core.result import MATCHING_STAGES  # lazy: it imports pixviz.core.selection (474 ms, measured)

    if not m:
        return ["  matching strategies: skipped (the scene has no mapping database)"]
    lines = ["matching strategies (interleaved per query, each from nothing cached): median t, matches, ms"]
    base = m[SIFT]["median_ms"]["total"]
    for label, row in m.items():
        ms = row["median_ms"]
        stages = ", ".join(f"{k} {ms[k]:.0f}" for k in ("network", *MATCHING_STAGES, "pnp") if k in ms)
        lines.append(f"  {label:<12} {row['median_t_err']:.4g} {row['median_matches']:6.0f} {ms['total']:8.1f} ms "
                     f"({ms['total'] / max(base, 1e-9):.2f}x sift; {stages})")
    return lines
