import time, torch, copy, sys
from pixviz.core.backbone import XFeatBackbone, _xfeat_trunk
torch.manual_seed(0)
bb = XFeatBackbone().eval()
x = torch.rand(1, 3, 480, 640)
def trunk(net, x): return _xfeat_trunk(net, x)[1]
def bench(f, x, n=30):
    with torch.inference_mode():
        for _ in range(5): f(x)
        ts=[]
        for _ in range(n):
            t=time.perf_counter(); f(x); ts.append(time.perf_counter()-t)
    ts.sort(); return 1e3*ts[len(ts)//2]
ref = None
with torch.inference_mode(): ref = trunk(bb.net, x)
res = {}
res['base'] = bench(lambda x: trunk(bb.net, x), x)
# BN folded
from torch.fx.experimental.optimization import fuse
net2 = copy.deepcopy(bb.net)
import torch.nn as nn
def fold(seq):
    for m in seq.modules():
        if m.__class__.__name__ == 'BasicLayer':
            conv, bn = m.layer[0], m.layer[1]
            w = conv.weight; std = (bn.running_var + bn.eps).sqrt()
            new = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, conv.dilation, bias=True)
            new.weight.data = w / std[:, None, None, None]
            new.bias.data = -bn.running_mean / std
            m.layer = nn.Sequential(new, nn.ReLU(inplace=True))
fold(net2)
with torch.inference_mode(): print('fold maxdiff', (trunk(net2, x) - ref).abs().max().item(), ref.abs().max().item())
res['fold'] = bench(lambda x: trunk(net2, x), x)
xc = x.contiguous(memory_format=torch.channels_last)
net3 = copy.deepcopy(net2).to(memory_format=torch.channels_last)
res['fold+cl'] = bench(lambda x: trunk(net3, x), xc)
class T(nn.Module):
    def __init__(s, n): super().__init__(); s.n = n
    def forward(s, x): return _xfeat_trunk(s.n, x)[1]
with torch.inference_mode():
    tr = torch.jit.optimize_for_inference(torch.jit.freeze(torch.jit.trace(T(copy.deepcopy(bb.net)).eval(), x)))
    print('jit maxdiff', (tr(x) - ref).abs().max().item())
res['jit_frozen_opt'] = bench(tr, x)
if 'compile' in sys.argv:
    c = torch.compile(T(net2).eval())
    with torch.inference_mode(): print('compile maxdiff', (c(x) - ref).abs().max().item())
    res['compile(fold)'] = bench(c, x)
print(res)
