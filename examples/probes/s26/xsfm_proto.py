import os, sys, time, torch, itertools, numpy as np, pycolmap, cv2, tempfile
from pathlib import Path
from pixviz.core.xfeat import XFeatExtractor, detect, mutual_nearest
from pixviz.data.reconstruct import list_images, camera_groups, _camera_id
src = Path(sys.argv[1]); work = Path(tempfile.mkdtemp(dir="/tmp/pv/s26/xsfm"))
names = list_images(src / "images")[:: int(sys.argv[2]) if len(sys.argv) > 2 else 1]
db_path = work / "database.db"
pycolmap.Database.open(db_path).close()
t0 = time.time()
for g in camera_groups(src / "images", names):
    r = pycolmap.ImageReaderOptions()
    pycolmap.import_images(db_path, src / "images", pycolmap.CameraMode.SINGLE, g[:1], r)
    r.existing_camera_id = _camera_id(db_path, g[0])
    if len(g) > 1: pycolmap.import_images(db_path, src / "images", pycolmap.CameraMode.SINGLE, g[1:], r)
ex = XFeatExtractor()
db = pycolmap.Database.open(db_path)
ids = {im.name: im.image_id for im in db.read_all_images()}
desc = {}
for n in names:
    rgb = cv2.imread(str(src / "images" / n))[..., ::-1].copy()
    f = detect(ex.maps(rgb), top_k=int(os.environ.get('TOPK', 4096)))
    db.write_keypoints(ids[n], f.uv_F2.astype(np.float32)); desc[n] = f.desc_FD
t1 = time.time()
pairs = list(itertools.combinations(names, 2))
if os.environ.get('SEQ'):
    from pixviz.data.sfm import sequential_pairs
    pairs = sequential_pairs(names, int(os.environ['SEQ']), quadratic=bool(os.environ.get('QUAD')))
for a, b in pairs:
    m = mutual_nearest(desc[a], desc[b], min_cossim=float(os.environ.get('COS', 0.82)))
    R = float(os.environ.get('RATIO', 1))
    if R < 1 and len(m):
        d = np.sort(2 - 2 * (torch.from_numpy(desc[a][m[:, 0]]) @ torch.from_numpy(desc[b]).T).numpy(), 1)
        m = m[np.sqrt(np.maximum(d[:, 0], 0)) < R * np.sqrt(np.maximum(d[:, 1], 0))]
    db.write_matches(ids[a], ids[b], m.astype(np.uint32))
db.close()
(work / "pairs.txt").write_text("".join(f"{a} {b}\n" for a, b in pairs))
t2 = time.time()
opts = pycolmap.TwoViewGeometryOptions(); opts.ransac.random_seed = 0
pycolmap.verify_matches(db_path, work / "pairs.txt", opts)
t3 = time.time()
(work / "models").mkdir()
o = pycolmap.IncrementalPipelineOptions(); o.random_seed = 0
if os.environ.get('NOEXTRA'): o.ba_refine_extra_params = False
if os.environ.get('COS'): pass
models = pycolmap.incremental_mapping(db_path, src / "images", work / "models", options=o)
t4 = time.time()
rec = max(models.values(), key=lambda r: r.num_reg_images())
print(f"{len(names)} images: registered {rec.num_reg_images()}, points {rec.num_points3D()}, reproj {rec.compute_mean_reprojection_error():.3f}; "
      f"xfeat {t1-t0:.1f}s match {t2-t1:.1f}s verify {t3-t2:.1f}s map {t4-t3:.1f}s; {work}")
from pixviz.data.scene import load_scene
from pixviz.data.geometry import umeyama
gt = load_scene(Path("/work/shared/data/templeRing_colmap"))
reg = sorted(im.name for im in rec.images.values() if im.has_pose)
est = np.array([rec.find_image_with_name(n).projection_center() for n in reg]); g = gt.centers(reg)
s, R, t = umeyama(est, g); al = s * est @ R.T + t
ext = np.linalg.norm(g.max(0) - g.min(0)); e = np.linalg.norm(al - g, axis=1) / ext
print([c.params.round(3).tolist() for c in rec.cameras.values()]); print(f"centres: median {np.median(e)*100:.3f}% max {e.max()*100:.3f}% of {ext:.2f}")
