import os, time, numpy as np, torch
from pathlib import Path
from pixviz.core.checkpoint import load_checkpoint
from pixviz.data.scene import load_scene
from pixviz.core.inference import predict
from pixviz.core.network import patches_at_cells
from pixviz.core.xfeat import detect
from pixviz.core.guided import cell_of, heat_at, keep_reliable
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
def t(fn, k=20):
    fn(); ts = []
    for _ in range(k):
        t0 = time.perf_counter(); fn(); ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 2)
p = predict(model, scene.load_rgb(scene.test_names[0]))
f = detect(p.backbone_maps, describe=False)
heat = heat_at(p, f.uv_F2); kept = keep_reliable(heat, 0.2, 1000)
cells = cell_of(p, f.uv_F2[kept])
U = np.unique(cells)
print("kept", len(kept), "cells", len(U))
print("cell_of", t(lambda: cell_of(p, f.uv_F2[kept])), "coords_at", t(lambda: p.coords_at(cells)))
# internals
hid = None
import pixviz.core.inference as inf
with torch.inference_mode():
    x = inf.prepare_image(scene.load_rgb(scene.test_names[0]), model.conf).tensor().unsqueeze(0)
    hid, feats = model.coord_features(x, backbone_heads=False)
    idx = torch.from_numpy(U)
    print("gather", t(lambda: patches_at_cells(hid, idx, 3, 5)))
    X = patches_at_cells(hid, idx, 3, 5)
    print("mlp", t(lambda: model.head_coords(X)), X.shape, X.dtype, X.is_contiguous())
    h = model.coord_head
    l0 = h.hidden[0]
    print("layer0", t(lambda: l0(X)), "rest", t(lambda: h.out(h.hidden[1:](l0(X)))))
    Xc = X.contiguous()
    print("mlp contiguous", t(lambda: model.head_coords(Xc)))
    q = torch.ao.quantization.quantize_dynamic(h, {torch.nn.Linear}, dtype=torch.qint8)
    print("int8 mlp", t(lambda: q(X)), "max diff (scene units)", float((model.coord_scale * (q(X) - h(X))).abs().max()),
          "median", float((model.coord_scale * (q(X) - h(X))).norm(dim=1).median()))
cl = {n: c.cell_contents for n, c in zip(p.coords_fn.__code__.co_freevars, p.coords_fn.__closure__)}
H = cl["hidden_1Chw"]
print("closure hidden", H.shape, H.dtype, H.is_contiguous(), H.stride(), "mine", hid.stride())
with torch.inference_mode():
    print("gather closure", t(lambda: patches_at_cells(H, idx, 3, 5)))
    XX = patches_at_cells(H, idx, 3, 5)
    print("mlp closure", t(lambda: model.head_coords(XX)), XX.stride(), torch.equal(XX, X))
