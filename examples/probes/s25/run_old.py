import sys, runpy
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f) and "editable" not in str(getattr(f, "__module__", ""))]
sys.path.insert(0, "/tmp/pv/s25/wt_old")
import pixviz
assert pixviz.__file__.startswith("/tmp/pv/s25/wt_old"), pixviz.__file__
sys.argv = ["pixviz"] + sys.argv[1:]
runpy.run_module("pixviz", run_name="__main__")
