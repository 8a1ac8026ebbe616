"""NetVLAD retrieval: our module with random weights, its two checkpoint formats, its input errors."""

import numpy as np
import pytest
import torch
from helpers.netvlad_mat import matconvnet_struct

from hps_core.errors import InputError
from hps_core.localization import netvlad
from hps_core.localization.netvlad import NetVLAD, NetVLADRetrieval, load_netvlad

URL = "https://cvg-data.inf.ethz.ch/hloc/netvlad/Pitts30K_struct.mat"


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = NetVLAD().eval()
    with torch.no_grad():  # a mean colour unlike the default, so that loading it is checked
        m.mean.copy_(torch.tensor([120.0, 110.0, 100.0]))
    return m


def _images():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:96, 0:128]
    a = np.stack([xx * 2, yy * 2, (xx + yy)], axis=2).astype(np.uint8)  # smooth ramps
    b = rng.integers(0, 256, size=(96, 128, 3), dtype=np.uint8)  # noise
    return a, b


def _batch(*images):
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0


def test_random_netvlad_gives_deterministic_distinct_unit_vectors(model):
    retrieval = NetVLADRetrieval(model=model)
    assert retrieval.name == "netvlad" and retrieval.conf == {"max_side": 1024}
    a, b = _images()
    va = retrieval(a)
    assert va.shape == (4096,) and va.dtype == np.float32
    assert np.all(np.isfinite(va))
    assert abs(np.linalg.norm(va) - 1.0) < 1e-5
    np.testing.assert_array_equal(retrieval(a), va)  # the same image, the same vector
    vb = retrieval(b)
    assert abs(np.linalg.norm(vb) - 1.0) < 1e-5
    # Different images, different vectors: random weights put all images close together
    # (cosine 0.997 here), yet five orders of magnitude above float noise.
    assert np.linalg.norm(va - vb) > 1e-2
    # A gray image is the RGB image with three equal channels.
    gray = a[:, :, 0]
    np.testing.assert_array_equal(retrieval(gray), retrieval(np.repeat(gray[:, :, None], 3, axis=2)))
    # max_side shrinks the image before the network: a 192x256 image at max_side 128 is
    # the 96x128 image (each 2x2 block of the large one is a pixel of the small one).
    big = np.repeat(np.repeat(b, 2, axis=0), 2, axis=1)
    np.testing.assert_allclose(NetVLADRetrieval(max_side=128, model=model)(big), vb, atol=1e-6)


def test_vlad_layer_equals_the_residual_sum_as_hloc_writes_it(model):
    """Our residual sum without the (B, D, K, N) tensor equals hloc's explicit one."""
    torch.manual_seed(1)
    x = torch.nn.functional.normalize(torch.randn(2, 512, 30), dim=1)
    vlad = model.vlad
    with torch.no_grad():
        soft = torch.softmax(vlad.assign(x), dim=1)  # (B, K, N)
        diff = x.unsqueeze(2) - vlad.centres.unsqueeze(0).unsqueeze(-1)  # (B, D, K, N)
        desc = torch.nn.functional.normalize((soft.unsqueeze(1) * diff).sum(-1), dim=1)
        expected = torch.nn.functional.normalize(desc.reshape(2, -1), dim=1)
        torch.testing.assert_close(vlad(x), expected, atol=1e-6, rtol=1e-5)


def test_state_dict_loads_back_exactly(model, tmp_path):
    path = tmp_path / "n.pth"
    torch.save(model.state_dict(), path)
    loaded = load_netvlad(path)
    assert not loaded.training
    want, got = model.state_dict(), loaded.state_dict()
    assert want.keys() == got.keys()
    for key in want:
        assert torch.equal(want[key], got[key]), key
    x = _batch(*_images())
    with torch.inference_mode():
        torch.testing.assert_close(loaded(x), model(x), atol=0, rtol=0)


def test_matconvnet_struct_file_loads_onto_the_same_network(model, tmp_path):
    from scipy.io import savemat

    path = tmp_path / "Pitts30K_struct.mat"
    savemat(path, matconvnet_struct(model))
    loaded = load_netvlad(path)
    for key, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value, atol=0, rtol=0, msg=key)
    x = _batch(*_images())
    with torch.inference_mode():
        torch.testing.assert_close(loaded(x), model(x), atol=1e-6, rtol=1e-5)


def test_missing_and_damaged_weights_are_input_errors(tmp_path):
    with pytest.raises(InputError) as missing:
        NetVLADRetrieval(weights_dir=str(tmp_path))
    assert "Pitts30K_struct.mat" in str(missing.value) and URL in str(missing.value)
    with pytest.raises(InputError) as explicit:
        load_netvlad(tmp_path / "Pitts30K_struct.mat")
    assert URL in str(explicit.value)

    garbage = tmp_path / "Pitts30K_struct.mat"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(InputError) as damaged:
        NetVLADRetrieval(weights_dir=str(tmp_path))
    assert str(garbage) in str(damaged.value)
    garbage_pth = tmp_path / "n.pth"
    garbage_pth.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not NetVLAD weights"):
        load_netvlad(garbage_pth)


def test_wrongly_shaped_checkpoints_are_input_errors(tmp_path):
    small = tmp_path / "small.pth"
    torch.save({"mean": torch.zeros(4), "extra": torch.zeros(1)}, small)
    with pytest.raises(InputError, match=r"mean has shape \(4,\), expected \(3,\)") as wrong:
        load_netvlad(small)
    assert "missing backbone.0.weight" in str(wrong.value) and "unexpected extra" in str(wrong.value)

    from scipy.io import savemat

    short = tmp_path / "short.mat"
    cells = np.empty(3, dtype=object)
    for i in range(3):
        cells[i] = {"name": f"x{i}", "type": "relu", "weights": np.empty(0, dtype=object)}
    savemat(short, {"net": {"layers": cells, "meta": {"normalization": {"averageImage": np.zeros(3)}}}})
    with pytest.raises(InputError, match="3 layers, expected at least 34"):
        load_netvlad(short)
    with pytest.raises(InputError, match="unknown NetVLAD checkpoint format"):
        small.rename(tmp_path / "small.bin")
        load_netvlad(tmp_path / "small.bin")


def test_module_constants_match_the_registered_weights():
    from hps_core.localization.weights import WEIGHTS

    assert WEIGHTS[netvlad.CHECKPOINT][1] == URL
