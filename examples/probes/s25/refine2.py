import os, time, pickle, numpy as np
from pathlib import Path
import pixviz.core.patch_align as pa
from pixviz.core.patch_align import _grid, _sample
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.core.selection import SelectConfig

def refine2(gray_HW, uv_N2, patches_NPP, *, iterations=3):
    n, side = len(uv_N2), patches_NPP.shape[-1]
    if not n:
        return uv_N2
    grid = _grid(side // 2 + 1)
    T = patches_NPP.reshape(n, -1).astype(np.float64)
    P = T.shape[1]
    sT, sTT = T.sum(1), (T * T).sum(1)
    uv = np.array(uv_N2, np.float64, copy=True)
    M = np.empty((n, 4, 4)); rhs = np.empty((n, 4))
    for _ in range(iterations):
        W = _sample(gray_HW, uv[:, None, :] + grid[None], side + 2).astype(np.float64)
        img = W[:, 1:-1, 1:-1].reshape(n, -1)
        gx = 0.5 * (W[:, 1:-1, 2:] - W[:, 1:-1, :-2]).reshape(n, -1)
        gy = 0.5 * (W[:, 2:, 1:-1] - W[:, :-2, 1:-1]).reshape(n, -1)
        cols = (gx, gy, -T)
        for a in range(3):
            for b in range(a, 3):
                M[:, a, b] = M[:, b, a] = np.einsum("np,np->n", cols[a], cols[b])
            M[:, a, 3] = M[:, 3, a] = -cols[a].sum(1)
            rhs[:, a] = -np.einsum("np,np->n", cols[a], img)
        M[:, 3, 3] = P
        rhs[:, 3] = img.sum(1)
        M[:, [0, 1, 2, 3], [0, 1, 2, 3]] += 1e-6
        step = np.linalg.solve(M, rhs[..., None])[..., 0]
        uv += np.clip(step[:, :2], -0.5, 0.5)
    far = np.linalg.norm(uv - uv_N2, axis=1) > 1.0
    uv[far] = uv_N2[far]
    return uv

if __name__ == "__main__":
    scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
    caps = pickle.load(open("/tmp/pv/s25/caps_align.pkl", "rb"))
    loc = open_localizer(scene, Path("examples/pixselect_default_cpu.pt"), device="cpu")
    obs = loc._observations(loc.xfeat_height(SelectConfig(strategy="guided", guided_features="xfeat")))
    for i in obs.train.names: obs.train.gray(i)
    def t(f, k=7):
        f(); ts = []
        for _ in range(k):
            t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
        return float(np.median(ts))
    a = b = 0; md = 0
    for gray, cam, pose, uv, xyz, pids in caps:
        ref = obs.nearest(np.asarray(pids), pose.center); k = np.flatnonzero(ref >= 0)
        patches, _, valid = pa.warp_patches(obs.train, obs.image_ids_M[ref[k]], obs.uv_M2[ref[k]], xyz[k], cam, pose, obs.conf.half)
        off, peak = pa.ncc_peaks(gray, uv[k], patches, 3)
        ok = valid & (peak >= 0.7)
        u0, P = uv[k][ok] + off[ok], patches[ok]
        a += t(lambda: pa.refine(gray, u0, P)); b += t(lambda: refine2(gray, u0, P))
        md = max(md, float(np.abs(pa.refine(gray, u0, P) - refine2(gray, u0, P)).max()))
    print("old", a / len(caps), "new", b / len(caps), "max diff px", md)
