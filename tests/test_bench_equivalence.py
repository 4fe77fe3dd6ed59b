"""The speed-ups of issue 14 compute what the libraries compute: the change points of ruptures'
KernelCPD and the weights of movement_primitives' CartesianDMP.imitate."""

import numpy as np
import ruptures as rpt
from movement_primitives.dmp import CartesianDMP
from synthetic import pick_place

from cobt import pipeline, primitives, segmentation
from cobt.demonstration import from_arrays


def test_kernel_change_points_are_ruptures_kernel_cpd_to_the_index():
    demo = pick_place(seed=3, realistic=True)
    speed = segmentation.speed_profile(demo).speed
    for penalty in (1e-3, 1e-2, 1e-1):
        for min_size in (2, 8):
            expected = rpt.KernelCPD(kernel="linear", min_size=min_size, jump=1)
            assert segmentation.kernel_change_points(speed, penalty, min_size) == list(
                expected.fit(speed[:, None]).predict(pen=penalty)
            )


def test_primitive_weights_are_cartesian_dmp_imitate_to_rounding(monkeypatch):
    fitted = []
    original = primitives._imitate

    def both(grid, y, n_weights, regularization):
        reference = CartesianDMP(
            execution_time=float(grid[-1]),
            dt=float(grid[1]),
            n_weights_per_dim=n_weights,
            int_dt=float(grid[1]),
        )
        reference.imitate(grid, y, regularization_coefficient=regularization)
        got = original(grid, y, n_weights, regularization)
        fitted.append((reference.get_weights(), got))
        return got

    monkeypatch.setattr(primitives, "_imitate", both)
    pipeline.learn(pick_place(seed=3, realistic=True), "p")
    assert len(fitted) == 5
    for expected, got in fitted:
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-9)


def test_the_dmp_defaults_are_cartesian_dmps():
    dmp = CartesianDMP(execution_time=2.0, n_weights_per_dim=primitives.N_WEIGHTS)
    assert dmp.alpha_y.tolist() == [primitives.ALPHA_Y] * 6
    assert dmp.beta_y.tolist() == [primitives.BETA_Y] * 6
    assert dmp.forcing_term_pos.overlap == dmp.forcing_term_rot.overlap == primitives.OVERLAP
    assert not dmp.smooth_scaling


def test_learning_loads_neither_scipy_interpolate_nor_scipy_ndimage(tmp_path):
    """The largest imports of a ``cobt learn`` process were two scipy packages learning does not
    use; the learned skill is the same (the weights test above)."""
    import subprocess
    import sys

    csv = tmp_path / "demo.csv"
    pick_place(seed=3, realistic=True).write_csv(csv)
    code = (
        "import sys; from cobt.cli import main; "
        f"main(['learn', {str(csv)!r}, '--name', 'p', '--kb', {str(tmp_path / 'kb')!r}]); "
        "print([m for m in ('scipy.interpolate', 'scipy.ndimage') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def _with_rests(demo, seconds: float):
    """``demo`` with its first and last 0.5 s repeated to add ``seconds`` of rest at each end."""
    n = int(seconds / float(np.median(np.diff(demo.t))))
    head = np.arange(n) % 250
    tail = demo.n_samples - 250 + np.arange(n) % 250
    idx = np.concatenate([head, np.arange(demo.n_samples), tail])
    dt = float(np.median(np.diff(demo.t)))
    objects = {o.name: np.hstack([o.positions, o.quaternions])[idx] for o in demo.objects}
    ee = np.hstack([demo.ee_positions, demo.ee_quaternions])[idx]
    return from_arrays(dt * np.arange(idx.shape[0]), ee, demo.gripper[idx], objects)


def test_long_rests_do_not_change_the_candidates(monkeypatch):
    demo = _with_rests(pick_place(seed=3, realistic=True), 60.0)
    split = segmentation.segment(demo)
    # the detector run over the whole signal, long rests included (the quadratic way)
    monkeypatch.setattr(
        segmentation,
        "_between_long_rests",
        lambda v, penalty, min_size, change_points, rest_band, grid_hz: change_points(
            v, penalty, min_size
        ),
    )
    assert segmentation.segment(demo).candidates == split.candidates
    assert len(split.candidates) >= 6
