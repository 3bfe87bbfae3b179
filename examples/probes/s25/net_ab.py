import os, time, numpy as np, torch, torch.nn.functional as F, warnings
warnings.filterwarnings("ignore")
from pathlib import Path
import pixviz.core.backbone as B
from pixviz.core.checkpoint import load_checkpoint
from pixviz.data.scene import load_scene
from pixviz.core.inference import predict
scene = load_scene(Path(os.path.expanduser("~/.cache/pixviz/scenes/synth-default-seed0")))
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
rgbs = [scene.load_rgb(n) for n in scene.test_names[:10]]
old_fwd, old_trunk = B.XFeatBackbone.forward, B._xfeat_trunk
def gray(x): return x if x.shape[1] == 1 else x.mean(dim=1, keepdim=True)
def new_trunk(net, x):
    x = net.norm(gray(x))
    x1 = net.block1(x); x2 = net.block2(x1 + net.skip1(x)); x3 = net.block3(x2); x4 = net.block4(x3); x5 = net.block5(x4)
    x4 = F.interpolate(x4, (x3.shape[-2], x3.shape[-1]), mode="bilinear")
    x5 = F.interpolate(x5, (x3.shape[-2], x3.shape[-1]), mode="bilinear")
    return x, net.block_fusion(x3 + x4 + x5)
CL = os.environ.get("CL") == "1"
def new_fwd(self, image_BCHW, *, heads=True):
    H, W = image_BCHW.shape[-2:]
    h, w = -(-H // self.stride), -(-W // self.stride)
    pad_h, pad_w = (-H) % B._XFEAT_MULTIPLE, (-W) % B._XFEAT_MULTIPLE
    x = gray(image_BCHW.float())
    if pad_h or pad_w:
        x = F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")
    x = x.contiguous(memory_format=torch.channels_last)
    fmt = torch.channels_last if CL else torch.contiguous_format
    if not heads:
        g, feats = new_trunk(self.net, x)
        feats = feats[..., :h, :w].contiguous(memory_format=fmt)
        return {"feats_B64hw": feats, "desc_B64hw": F.normalize(feats, dim=1),
                "gray_B1HW": g[..., :h * self.stride, :w * self.stride].contiguous()}
    raise NotImplementedError
def run(fwd, trunk):
    B.XFeatBackbone.forward, B._xfeat_trunk = fwd, trunk
    ts = []
    for r in rgbs:
        t0 = time.perf_counter(); p = predict(model, r); p.backbone_maps; ts.append((time.perf_counter() - t0) * 1e3)
    return ts, p
A, Bn = [], []
for rep in range(8):
    a, pa = run(old_fwd, old_trunk); b, pb = run(new_fwd, new_trunk); A += a; Bn += b
print("old", np.median(A), "new", np.median(Bn), "CL", CL)
print("heat diff", float(np.abs(pa.heatmap_hw - pb.heatmap_hw).max()), "rel diff", float(np.abs(pa.reliability_hw - pb.reliability_hw).max()))
cells = np.arange(0, 4800, 7)
print("coords diff", float(np.abs(pa.coords_at(cells) - pb.coords_at(cells)).max()))
