"""Median stage ms per set from a compare --out folder; total's share of sift's."""
import json, sys, numpy as np
from pathlib import Path
root = Path(sys.argv[1])
rows = {}
for d in sorted(root.iterdir()):
    rs = [json.loads(l) for l in open(d / "results.jsonl")]
    st = sorted({k for r in rs for k in r["timings"]})
    rows[d.name] = ({k: float(np.median([r["timings"].get(k, 0) for r in rs])) for k in st},
                    float(np.median([r["t_err"] if r["t_err"] is not None else np.inf for r in rs])), float(np.median([r["n_keypoints"] for r in rs])))
base = rows.get("sift", ({"total": 1},))[0]["total"]
for n, (ms, t, k) in rows.items():
    print(f"{n:16s} t {t*100:.3f} cm  kps {k:.0f}  total {ms['total']:.0f} ms ({ms['total']/base:.2f}x)  " +
          ", ".join(f"{s} {ms[s]:.0f}" for s in ("network", "xfeat", "keypoints", "extract", "filter", "candidates", "match", "align", "pnp") if s in ms))
