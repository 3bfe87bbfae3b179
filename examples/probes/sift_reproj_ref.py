import sys, numpy as np
from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.core.strategies import pnp_for
from pixviz.data.geometry import project
from pixviz.data.scene import load_scene
scene = load_scene(sys.argv[1]); model = load_checkpoint(sys.argv[2])[0]
loc = Localizer(scene, model, feature_maps=None)
for s in ["sift", "guided"]:
    sel = SelectConfig(strategy=s); pnp = pnp_for(s, PnPConfig()); t, res, nin = [], [], []
    for n in scene.test_names[::2]:
        r = loc.localize(n, sel, pnp); t.append(r.t_err if r.ok else np.inf)
        if r.ok:
            uv, _ = project(scene.camera(n), loc.ground_truth(n).pose, r.xyz_N3[r.inlier_mask_N])
            res.append(np.median(np.linalg.norm(uv - r.uv_N2[r.inlier_mask_N], axis=1))); nin.append(r.n_inliers)
    print(s, f"median t {np.median(t)*100:.2f} cm inliers {np.median(nin):.0f} reproj under GT {np.median(res):.2f} px", flush=True)
