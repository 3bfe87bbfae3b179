import torch, warnings
warnings.filterwarnings("ignore")
from pixviz.core.checkpoint import load_checkpoint
from torch.profiler import profile, ProfilerActivity
model, _ = load_checkpoint("examples/pixselect_default_cpu.pt")
bb = model.backbone
g = torch.rand(1, 1, 480, 640)
with torch.inference_mode():
    bb(g, heads=False)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        bb(g, heads=False)
for e in prof.key_averages(group_by_input_shape=True):
    if "slow_conv" in e.key or e.key in ("aten::sum", "aten::copy_", "aten::native_batch_norm", "aten::mkldnn_convolution"):
        print(e.key, e.count, round(e.self_cpu_time_total / 1e3, 3), "ms", str(e.input_shapes)[:110])
print(bb.net.skip1, bb.net.block1[0])
