#!/bin/bash
cd /work/main
D=~/.cache/pixviz/scenes/synth-default-seed0
export PIXVIZ_PROGRESS=0
S=/tmp/pv/s25
date > $S/cmp.start
.venv/bin/pixviz compare $D examples/pixselect_default_cpu.pt --sets sift,xfeat,guided,guided_noheat,guided_noprior --guided-features xfeat --out $S/cmp_gx > $S/cmp_gx.txt 2>&1
.venv/bin/pixviz compare /tmp/pv/tp /tmp/pv/tp.pt --sets sift,xfeat,guided,guided_noheat,guided_noprior --guided-features xfeat --out $S/cmp_tp > $S/cmp_tp.txt 2>&1
.venv/bin/pixviz compare /tmp/pv/hd examples/pixselect_default_cpu.pt --sets sift,xfeat,guided,guided_noheat,guided_noprior --guided-features xfeat --sift-max-size 640 --out $S/cmp_hd > $S/cmp_hd.txt 2>&1
.venv/bin/pixviz compare $D examples/pixselect_default_cpu.pt --out $S/cmp_default > $S/cmp_default.txt 2>&1
date > $S/cmp.end
