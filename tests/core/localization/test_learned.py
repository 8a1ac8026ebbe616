"""Learned features by name: SuperPoint (our module), DISK, ALIKED and LightGlue (kornia),
built from weights files in their official layouts. No official weights are available
here, so every model has random weights, written in the layout its authors publish: the
tests check loading, shapes, determinism and the whole map-and-localize chain, not the
quality of the matches."""

import json

import numpy as np
import pytest
import torch
from helpers import localize_images, run_hps

from hps_core.errors import InputError
from hps_core.localization.database import FeatureDatabase
from hps_core.localization.features import make_extractor
from hps_core.localization.learned import build_lightglue, lightglue_state
from hps_core.localization.matching import make_matcher
from hps_core.localization.superpoint import SuperPointExtractor, SuperPointNet, _nms
from hps_core.localization.weights import WEIGHTS


def _image(seed=0, h=120, w=160):
    import cv2

    rng = np.random.default_rng(seed)
    noise = (rng.random((h, w, 3)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(noise, (5, 5), 1.5)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A weights folder of random models in the official files' layouts: SuperPoint's plain
    state dict, DISK's under "extractor", ALIKED's plain, LightGlue's with its old key names."""
    from kornia.feature import ALIKED, DISK

    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("weights")
    models = {"superpoint": SuperPointNet(), "disk": DISK(), "aliked": ALIKED()}
    torch.save(models["superpoint"].state_dict(), folder / "superpoint_v1.pth")
    torch.save({"extractor": models["disk"].state_dict()}, folder / "depth-save.pth")
    torch.save(models["aliked"].state_dict(), folder / "aliked-n16.pth")
    for name in ("superpoint", "disk", "aliked"):
        lg = build_lightglue(name)
        # The released files name the attention blocks self_attn.N / cross_attn.N.
        old = {}
        for key, value in lg.state_dict().items():
            parts = key.split(".")
            if parts[0] == "transformers" and parts[2] in ("self_attn", "cross_attn"):
                key = ".".join([parts[2], parts[1], *parts[3:]])
            old[key] = value
        assert any(k.startswith("self_attn.0.") for k in old)
        torch.save(old, folder / f"{name}_lightglue.pth")
        models[f"{name}_lightglue"] = lg
    return folder, models


@pytest.fixture(scope="module")
def netvlad_weights(weights):
    """A random NetVLAD in the weights folder, as the MatConvNet struct file hloc downloads."""
    from helpers.netvlad_mat import matconvnet_struct
    from scipy.io import savemat

    from hps_core.localization.netvlad import NetVLAD

    torch.manual_seed(1)
    savemat(weights[0] / "Pitts30K_struct.mat", matconvnet_struct(NetVLAD().eval()))
    return weights[0]


@pytest.mark.parametrize("name", ["superpoint", "disk", "aliked"])
def test_a_saved_state_dict_loads_back_exactly(weights, name):
    folder, models = weights
    extractor = make_extractor(name, str(folder), max_keypoints=300)
    loaded = extractor.net if name == "superpoint" else extractor.model
    original = models[name].state_dict()
    assert loaded.state_dict().keys() == original.keys()
    for key, value in loaded.state_dict().items():
        assert torch.equal(value, original[key]), key
    assert not loaded.training


@pytest.mark.parametrize("name,dim", [("superpoint", 256), ("disk", 128), ("aliked", 128)])
def test_learned_extractors_give_unit_descriptors_inside_the_image_deterministically(weights, name, dim):
    folder, _ = weights
    extractor = make_extractor(name, str(folder), max_keypoints=300)
    image = _image()
    feats = extractor(image)
    assert 0 < len(feats) <= 300
    assert feats.keypoints.shape == (len(feats), 2) and feats.descriptors.shape == (len(feats), dim)
    assert feats.size == (160, 120)
    assert np.allclose(np.linalg.norm(feats.descriptors, axis=1), 1, atol=1e-5)
    assert (feats.keypoints >= 0).all() and (feats.keypoints < [160, 120]).all()
    assert (np.diff(feats.scores) <= 0).all()  # strongest first
    again = extractor(image)
    assert np.array_equal(feats.keypoints, again.keypoints) and np.array_equal(feats.descriptors, again.descriptors)
    assert extractor.conf["max_keypoints"] == 300 and "weights_dir" not in extractor.conf


def test_superpoint_keeps_the_borders_free_and_gray_equals_rgb(weights):
    folder, _ = weights
    extractor = make_extractor("superpoint", str(folder), max_keypoints=4096, keypoint_threshold=0.0)
    image = _image(1)
    feats = extractor(image)
    assert (feats.keypoints >= 4).all() and (feats.keypoints < np.array([160, 120]) - 4).all()
    import cv2

    gray = extractor(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
    assert np.array_equal(gray.descriptors, feats.descriptors)


def test_superpoint_nms_keeps_the_strongest_of_close_peaks_only():
    heat = torch.zeros(1, 1, 40, 40)
    heat[0, 0, 10, 10], heat[0, 0, 10, 13] = 0.9, 0.5  # 3 px apart: one survives
    heat[0, 0, 30, 30] = 0.7  # far from both
    kept = _nms(heat, 4)[0, 0]
    assert {tuple(p) for p in torch.nonzero(kept).tolist()} == {(10, 10), (30, 30)}
    assert kept[10, 10] == 0.9 and kept[30, 30] == 0.7


def test_superpoint_finds_the_corners_of_a_drawn_shape_with_its_own_heatmap():
    """The post-processing reads the detector's cells in the right order: a network whose
    detector head puts all of a cell's mass on one sub-pixel gives keypoints exactly there."""
    net = SuperPointNet()
    # Every cell says "keypoint at sub-position (row 2, col 5)" with certainty.
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.convPb.bias[2 * 8 + 5] = 50.0
    feats = SuperPointExtractor(max_keypoints=10_000, nms_radius=1, remove_borders=0, net=net)(_image())
    xs, ys = feats.keypoints[:, 0].astype(int), feats.keypoints[:, 1].astype(int)
    assert len(feats) == (160 // 8) * (120 // 8)
    assert set(xs % 8) == {5} and set(ys % 8) == {2}


def test_lightglue_loads_the_released_key_names_and_matches_within_range(weights):
    folder, models = weights
    state = lightglue_state(folder / "superpoint_lightglue.pth")
    assert state.keys() == models["superpoint_lightglue"].state_dict().keys()
    match = make_matcher("lightglue", extractor="superpoint", weights_dir=str(folder))
    for key, value in match.model.state_dict().items():
        assert torch.equal(value, models["superpoint_lightglue"].state_dict()[key]), key
    extractor = make_extractor("superpoint", str(folder), max_keypoints=200)
    a, b = extractor(_image(0)), extractor(_image(1))
    match.model.conf.filter_threshold = 0.0  # random weights score low: take every assignment
    pairs = match(a, b)
    assert pairs.dtype == np.int64 and pairs.shape[1] == 2 and len(pairs) > 0
    assert (pairs[:, 0] < len(a)).all() and (pairs[:, 1] < len(b)).all()
    assert len(np.unique(pairs[:, 0])) == len(pairs) and len(np.unique(pairs[:, 1])) == len(pairs)
    assert np.array_equal(pairs, match(a, b))


def test_lightglue_refuses_features_it_has_no_weights_for(weights):
    with pytest.raises(
        InputError, match="lightglue matches superpoint, disk, aliked features; this database holds sift"
    ):
        make_matcher("lightglue", extractor="sift", weights_dir=str(weights[0]))


def test_a_missing_weights_file_names_the_file_and_where_to_get_it(tmp_path):
    for name, file in (("superpoint", "superpoint_v1.pth"), ("disk", "depth-save.pth"), ("aliked", "aliked-n16.pth")):
        with pytest.raises(InputError) as err:
            make_extractor(name, str(tmp_path))
        assert err.value.source == str(tmp_path / file) and WEIGHTS[file][1] in err.value.problem
    (tmp_path / "superpoint_v1.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not SuperPoint weights"):
        make_extractor("superpoint", str(tmp_path))


@pytest.mark.slow
def test_map_and_localize_with_learned_features_by_name(netvlad_weights, tiny_capture, tmp_path):
    """The whole chain with SuperPoint and NetVLAD (random weights): `hps map` records the
    extractor and the retrieval in the database, `hps localize` rebuilds both from there,
    with mutual-ratio matching and with LightGlue, twice with the same result; a missing
    weights file, and an extractor or retrieval other than the database's, exit 2 and
    write nothing."""
    from hps_core.synth.queries import near_database_queries

    folder = netvlad_weights
    scene = tiny_capture / "scene"
    db = tmp_path / "db.h5"
    mapping = [
        "map",
        "--scan",
        str(scene / "scan.ply"),
        "--images",
        str(scene / "database" / "images"),
        "--cameras",
        str(scene / "database" / "cameras.json"),
        "--poses",
        str(scene / "database" / "poses.json"),
        "--out",
        str(db),
        "--set",
        "map.extractor=superpoint",
        "--set",
        "map.max_keypoints=1024",
        "--set",
        "map.retrieval=netvlad",
        "--set",
        "map.codebook_size=16",
    ]
    missing = run_hps(*mapping, "--set", f"map.weights_dir={tmp_path / 'empty'}")
    assert missing.returncode == 2 and "superpoint_v1.pth" in missing.stderr, missing.stderr
    assert WEIGHTS["superpoint_v1.pth"][1] in missing.stderr and not db.exists()

    result = run_hps(*mapping, "--set", f"map.weights_dir={folder}")
    assert result.returncode == 0, result.stderr
    database = FeatureDatabase.load(db)
    assert database.extractor["name"] == "superpoint" and database.extractor["max_keypoints"] == 1024
    assert "weights_dir" not in database.extractor
    assert database.retrieval == {"name": "netvlad", "max_side": 1024}
    assert database.global_descriptors.shape == (len(database.images), 4096)
    assert all(im.descriptors.shape[1] == 256 for im in database.images)
    assert sum(len(im.points3d) for im in database.images) > 1000

    queries = tmp_path / "queries"
    near_database_queries(tiny_capture, queries, 3, seed=2)
    camera, images = queries / "query_camera.json", queries / "images"
    common = ("--set", f"localize.weights_dir={folder}", "--max-side", "320")
    for matcher in ("mutual_ratio", "lightglue"):
        outs = []
        for run in range(2):
            out = tmp_path / f"{matcher}{run}" / "localization.json"
            extra = ("--top-k", "3", "--set", f"localize.matcher={matcher}")
            result = localize_images(db, camera, images, out, *common, *extra)
            assert result.returncode == 0, result.stderr
            stats = json.loads((out.parent / "localization_stats.json").read_text())["frames"]
            assert len(stats) == 3 and all(s["keypoints"] > 0 for s in stats.values())
            outs.append((out.read_text(), [s["matches"] for s in stats.values()]))
        assert outs[0] == outs[1], matcher  # deterministic

    wrong = localize_images(
        db, camera, images, tmp_path / "wrong" / "l.json", *common, "--set", "localize.extractor=disk"
    )
    assert wrong.returncode == 2 and str(db) in wrong.stderr and "superpoint features" in wrong.stderr
    wrong = localize_images(
        db, camera, images, tmp_path / "wrong" / "l.json", *common, "--set", "localize.retrieval=vlad"
    )
    assert wrong.returncode == 2 and "described by netvlad" in wrong.stderr
    assert not (tmp_path / "wrong" / "l.json").exists()
