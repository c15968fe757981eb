import numpy as np
import torch

from models.inference.calibration import Calibrator, FastCalibrator, fit_calibrator


def test_output_strictly_inside_unit_interval() -> None:
    torch.manual_seed(0)
    cal = Calibrator()
    with torch.no_grad():
        cal.fc3.bias.fill_(1e3)
        hi = cal(torch.tensor([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]]))
        cal.fc3.bias.fill_(-1e3)
        lo = cal(torch.tensor([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]]))
    for p in (hi, lo):
        assert bool(((p > 0) & (p < 1)).all())
    fast = FastCalibrator(cal)
    out = fast(np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]]))
    assert ((out > 0) & (out < 1)).all()


def test_architecture_is_3_32_64_1() -> None:
    cal = Calibrator()
    assert (cal.fc1.in_features, cal.fc1.out_features) == (3, 32)
    assert (cal.fc2.out_features, cal.fc3.out_features) == (64, 1)


def _synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ent = rng.uniform(0, np.log(4), n)
    mi = rng.uniform(0, 0.05, n) * ent
    du = rng.uniform(0, 1, n)
    p_correct = 1 / (1 + np.exp(6 * (ent - 0.7)))
    correct = rng.random(n) < p_correct
    return np.stack([ent, mi, du], axis=1), correct


def test_fit_learns_that_low_entropy_means_correct() -> None:
    u, correct = _synthetic(1200, 0)
    cal, report = fit_calibrator(u, correct, raw_confidence=np.full(len(u), 0.99), epochs=30)
    with torch.no_grad():
        p = cal(torch.tensor([[0.1, 0.0, 0.5], [1.3, 0.03, 0.5]], dtype=torch.float32))
    assert float(p[0]) > 0.85 and float(p[1]) < 0.2
    assert report.ece_calibrated < 0.06 < report.ece_raw
    np.testing.assert_allclose(
        FastCalibrator(cal)(u[:50]),
        cal(torch.as_tensor(u[:50], dtype=torch.float32)).detach().numpy(),
        atol=1e-5,
        rtol=1e-5,
    )


def test_fit_is_seeded() -> None:
    u, correct = _synthetic(300, 1)
    a, _ = fit_calibrator(u, correct, epochs=3, seed=5)
    b, _ = fit_calibrator(u, correct, epochs=3, seed=5)
    for (ka, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        torch.testing.assert_close(va, vb, msg=ka)
