import numpy as np, cv2
from pathlib import Path
from pixviz.core.xfeat import XFeatExtractor, detect, mutual_nearest
from pixviz.data.scene import load_scene
from pixviz.data.sfm import epipolar_inliers
sc = load_scene(Path("/work/shared/data/templeRing_colmap"))
names = sorted(sc.names)
ex = XFeatExtractor()
F = {}
for n in names[:6] + names[10:11]:
    F[n] = detect(ex.maps(sc.load_rgb(n)))
import inspect; print(inspect.signature(epipolar_inliers))
for j in (1, 2, 4):
    a, b = names[0], names[j]
    m = mutual_nearest(F[a].desc_FD, F[b].desc_FD)
    ok = epipolar_inliers(sc, a, b, F[a].uv_F2[m[:, 0]], F[b].uv_F2[m[:, 1]], max_px=2.0)
    print(a, b, len(F[a]), len(m), "epipolar inliers", int(np.sum(ok)))
for n in names[20:24]:
    F[n] = detect(ex.maps(sc.load_rgb(n)))
for b in names[20:24]:
    a = names[0]
    m = mutual_nearest(F[a].desc_FD, F[b].desc_FD)
    disp = np.linalg.norm(F[a].uv_F2[m[:, 0]] - F[b].uv_F2[m[:, 1]], axis=1)
    print(a, b, len(m), "stationary <2px", int((disp < 2).sum()), "median disp", np.median(disp).round(1))
rgb = sc.load_rgb(names[0]); print("dark pixels share", (rgb.max(2) < 10).mean().round(3))
u = F[names[0]].uv_F2; g = rgb.max(2)[u[:,1].astype(int), u[:,0].astype(int)]; print("keypoints on dark (<10)", (g < 10).mean().round(3))
import torch
def ratio_mnn(A, B, r):
    m = mutual_nearest(A, B)
    d = 2 - 2 * (torch.from_numpy(A[m[:, 0]]) @ torch.from_numpy(B).T).numpy()
    d.sort(1)
    ok = np.sqrt(np.maximum(d[:, 0], 0)) < r * np.sqrt(np.maximum(d[:, 1], 0))
    return m[ok]
for b in [names[1], names[2], names[4], names[10], names[22]]:
    a = names[0]
    for r in (1.0, 0.95, 0.9, 0.85):
        m = ratio_mnn(F[a].desc_FD, F[b].desc_FD, r) if b in F else None
        if m is None: continue
        ok = epipolar_inliers(sc, a, b, F[a].uv_F2[m[:, 0]], F[b].uv_F2[m[:, 1]], max_px=2.0)
        print(a, b, r, len(m), "GT-epipolar", int(ok.sum()))
