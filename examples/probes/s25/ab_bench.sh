#!/bin/bash
cd /work/main
export PIXVIZ_PROGRESS=0
S=/tmp/pv/s25
B="bench --scene $HOME/.cache/pixviz/scenes/synth-default-seed0 --ckpt examples/pixselect_default_cpu.pt --networks xfeat --max-queries 20"
.venv/bin/python $S/run_old.py $B > $S/ab_old.txt 2>&1
.venv/bin/python -m pixviz $B > $S/ab_new.txt 2>&1
date > $S/ab.end
