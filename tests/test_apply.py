"""Resculptor apply: pass-through, bind pose, volume, parametric vs arclength, kernel vs reference."""
import numpy as np
import pytest

from nodes.algo.apply import apply_resculptor, apply_resculptor_reference
from nodes.algo.bind import bind_resculptor
from nodes.values import Curve
from tests.test_bind import line_curve
from tests.test_geodesic import sphere


def capped_tube(radius=0.5, length=2.0, around=48, along=40, rings=6):
    """A closed tube around the z axis from z = 0 to ``length``: wall plus two flat caps made of
    concentric rings, outward faces. Returns points, faces."""
    angle = np.linspace(0, 2 * np.pi, around, endpoint=False)
    ring = np.c_[np.cos(angle), np.sin(angle)]
    z = np.linspace(0, length, along)
    wall = np.array([[radius * c, radius * s, zz] for zz in z for c, s in ring])
    points = [wall]
    faces = []
    idx = np.arange(along * around).reshape(along, around)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    faces += [np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    count = len(wall)
    for zz, edge, flip in ((0.0, idx[0], True), (length, idx[-1], False)):
        previous = edge
        for r in np.linspace(radius, 0, rings + 1)[1:-1]:
            new = count + np.arange(around)
            points.append(np.c_[r * ring, np.full(around, zz)])
            count += around
            pa, pb = previous, np.roll(previous, -1)
            na, nb = new, np.roll(new, -1)
            quad = [np.c_[pa, pb, nb], np.c_[pa, nb, na]]
            faces += [q[:, ::-1] if flip else q for q in quad]
            previous = new
        centre = count
        points.append([[0.0, 0.0, zz]])
        count += 1
        tri = np.c_[previous, np.roll(previous, -1), np.full(around, centre)]
        faces.append(tri[:, ::-1] if flip else tri)
    return np.vstack(points), np.vstack(faces)


def volume(points, faces):
    p = points[faces]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0


def test_capped_tube_volume_is_outward():
    points, faces = capped_tube()
    assert volume(points, faces) == pytest.approx(np.pi * 0.25 * 2.0, rel=0.01)


def tube_binding(**kw):
    points, faces = capped_tube()
    curve = line_curve([0, 0, 0], [0, 0, 2.0], count=6)
    params = dict(falloff_distance=50.0, falloff_curvature=1.0, distance_metric="euclidean",
                  volume_distance=1.0, volume_width=0.5)
    params.update(kw)
    return points, faces, curve, bind_resculptor(points, faces, curve, **params)


@pytest.mark.parametrize("parameterization", ["parametric", "arclength"])
def test_tube_keeps_its_volume_under_axial_compression(parameterization):
    points, faces, curve, binding = tube_binding()
    assert np.allclose(binding.volume_weights[np.hypot(points[:, 0], points[:, 1]) > 0.499], 1.0)
    compressed = curve.with_points(curve.points * [1, 1, 0.7])
    before = volume(points, faces)
    kept = apply_resculptor(binding, points, curve, compressed, parameterization, volume_envelope=1.0)
    lost = apply_resculptor(binding, points, curve, compressed, parameterization, volume_envelope=0.0)
    assert volume(kept, faces) / before == pytest.approx(1.0, abs=0.02)
    assert volume(lost, faces) / before == pytest.approx(0.7, abs=0.02)
    # stretch pinches: less than the 1.3 the primary alone gives
    stretched = curve.with_points(curve.points * [1, 1, 1.3])
    pinched = apply_resculptor(binding, points, curve, stretched, parameterization)
    assert volume(pinched, faces) / before == pytest.approx(1.0, abs=0.02)


def test_kinematic_compression_alone_is_compensated():
    """Rk itself compressed (the skinning squashed it), no resculpt: the volume term acts."""
    points, faces, curve, binding = tube_binding()
    squash = curve.with_points(curve.points * [1, 1, 0.7])
    kinematic = points * [1, 1, 0.7]
    out = apply_resculptor(binding, kinematic, squash, squash, "parametric")
    assert volume(out, faces) / volume(points, faces) == pytest.approx(1.0, abs=0.02)


def sliding_setup():
    points, faces = capped_tube(radius=0.3, length=4.0, along=60)
    curve = line_curve([0, 0, 0], [0, 0, 4.0], count=7)
    binding = bind_resculptor(points, faces, curve, falloff_distance=20.0, falloff_curvature=1.0,
                              distance_metric="euclidean", volume_distance=1.0, volume_width=0.3)
    return points, faces, curve, binding


def test_sliding_control_points_along_a_straight_curve():
    points, faces, curve, binding = sliding_setup()
    slid = curve.points.copy()
    slid[1:-1, 2] += np.array([0.25, -0.2, 0.3, 0.1, -0.15])  # same line, same ends, new spacing
    slid_curve = curve.with_points(slid)
    parametric = apply_resculptor(binding, points, curve, slid_curve, "parametric", volume_envelope=0.0)
    move = parametric - points
    assert np.abs(move[:, 2]).max() > 0.05  # moves ...
    assert np.abs(move[:, :2]).max() < 1e-12  # ... along the tangent only
    arclength = apply_resculptor(binding, points, curve, slid_curve, "arclength")
    assert np.abs(arclength - points).max() < 1e-6 * 4.0


def test_arclength_mode_restores_bind_spacing_under_uneven_stretch():
    points, faces, curve, binding = sliding_setup()

    def stretch(z):  # uneven along the axis, ends fixed
        return z + 0.35 * np.sin(np.pi * z / 4.0) * (1 + 0.5 * np.cos(np.pi * z / 2.0))

    kinematic = points.copy()
    kinematic[:, 2] = stretch(points[:, 2])
    rk = curve.with_points(np.c_[curve.points[:, :2], stretch(curve.points[:, 2])])
    slide = apply_resculptor(binding, kinematic, rk, rk, "arclength")
    stay = apply_resculptor(binding, kinematic, rk, rk, "parametric", volume_envelope=0.0)
    assert stay is kinematic  # unchanged curve, parametric, no volume term: the input itself
    before = np.abs(kinematic[:, 2] - points[:, 2]).mean()
    after = np.abs(slide[:, 2] - points[:, 2]).mean()
    assert before > 0.1 and after < 0.2 * before  # Rk only approximates the stretch of the skin
    half = apply_resculptor(binding, kinematic, rk, rk, "arclength", sliding=0.5)
    assert after < np.abs(half[:, 2] - points[:, 2]).mean() < before


@pytest.mark.parametrize("parameterization", ["parametric", "arclength"])
@pytest.mark.parametrize("metric", ["geodesic", "euclidean"])
def test_bind_pose_leaves_the_mesh_in_place(parameterization, metric):
    points, faces = sphere(3000)
    curve = Curve([[1, 0, 0], [0.9, 0.4, 0.1], [0.6, 0.8, 0.0], [0.2, 0.9, 0.3], [0.0, 0.8, 0.6]], 3)
    binding = bind_resculptor(points, faces, curve, 0.8, 2.0, metric, volume_distance=0.5, volume_width=0.5)
    assert binding.active_count > 300
    same = curve.with_points(curve.points.copy())  # equal, not the same object
    for volume_envelope in (0.0, 1.0, -2.0):
        out = apply_resculptor(binding, points, same, curve.with_points(curve.points.copy()),
                               parameterization, volume_envelope=volume_envelope)
        diagonal = np.linalg.norm(points.max(0) - points.min(0))
        assert np.abs(out - points).max() <= 1e-9 * diagonal


def test_zero_envelope_and_unchanged_curve_pass_the_input_through():
    points, faces, curve, binding = tube_binding()
    points = points.copy()
    points[0, 0] = -0.0
    moved = curve.with_points(curve.points * [1, 1, 0.8])
    for mode in ("parametric", "arclength"):
        assert apply_resculptor(binding, points, curve, moved, mode, envelope=0.0) is points
    assert apply_resculptor(binding, points, curve, curve, "parametric", volume_envelope=0.0) is points
    equal = curve.with_points(curve.points.copy())
    assert apply_resculptor(binding, points, curve, equal, "parametric", volume_envelope=0.0) is points


def random_binding(seed):
    rng = np.random.default_rng(seed)
    points, faces = sphere(2000)
    control = np.c_[np.linspace(-0.8, 0.8, 8), 0.3 * rng.normal(size=8), np.zeros(8)]
    control[:, 2] = np.sqrt(np.clip(1 - control[:, 0] ** 2 - control[:, 1] ** 2, 0, 1))
    curve = Curve(control, 3)
    return rng, points, curve, bind_resculptor(points, faces, curve, 0.7, 1.5, volume_distance=0.6, volume_width=0.4)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("parameterization", ["parametric", "arclength"])
def test_kernel_matches_numpy_reference(seed, parameterization):
    rng, points, curve, binding = random_binding(seed)
    rk = curve.with_points(curve.points + 0.05 * rng.normal(size=curve.points.shape))
    rr = rk.with_points(rk.points + 0.1 * rng.normal(size=curve.points.shape))
    vin = points + 0.01 * rng.normal(size=points.shape)
    for sliding, envelope, vol in ((1.0, 1.0, 1.0), (0.3, 0.6, -1.5), (0.0, 0.25, 3.0)):
        fast = apply_resculptor(binding, vin, rk, rr, parameterization, sliding, envelope, vol)
        slow = apply_resculptor_reference(binding, vin, rk, rr, parameterization, sliding, envelope, vol)
        assert np.allclose(fast, slow, rtol=0, atol=1e-12)
        untouched = np.setdiff1d(np.arange(len(points)), binding.active)
        assert np.array_equal(fast[untouched], vin[untouched])
        assert not np.array_equal(fast[binding.active], vin[binding.active])



@pytest.mark.parametrize("degree", [1, 3])
@pytest.mark.parametrize("parameterization", ["parametric", "arclength"])
def test_threaded_kernel_matches_numpy_reference(degree, parameterization, monkeypatch):
    """The threaded build (the node's from THREADED_ACTIVE active vertices), forced whatever the
    machine's thread count, on more active vertices than the threading minimum."""
    from nodes.algo import apply

    monkeypatch.setattr(apply, "use_threads", lambda count, threaded=None: bool(threaded))
    monkeypatch.setitem(apply._apply_kernels, False, None)        # the serial build must not run
    rng = np.random.default_rng(degree)
    points, faces = sphere(6000)
    control = np.c_[np.linspace(-0.8, 0.8, 6), 0.3 * rng.normal(size=6), np.zeros(6)]
    control[:, 2] = np.sqrt(np.clip(1 - control[:, 0] ** 2 - control[:, 1] ** 2, 0, 1))
    curve = Curve(control, degree)
    binding = bind_resculptor(points, faces, curve, 1.5, 1.5, "euclidean", volume_distance=0.6, volume_width=0.4)
    assert binding.active_count >= 4096
    rk = curve.with_points(curve.points + 0.05 * rng.normal(size=curve.points.shape))
    rr = rk.with_points(rk.points + 0.1 * rng.normal(size=curve.points.shape))
    vin = points + 0.01 * rng.normal(size=points.shape)
    fast = apply_resculptor(binding, vin, rk, rr, parameterization, 0.7, 0.8, 1.3, threaded=True)
    slow = apply_resculptor_reference(binding, vin, rk, rr, parameterization, 0.7, 0.8, 1.3)
    assert np.allclose(fast, slow, rtol=0, atol=1e-12)
    assert not np.array_equal(fast[binding.active], vin[binding.active])

def test_mismatched_inputs_are_refused():
    _, points, curve, binding = random_binding(0)
    other = Curve(np.zeros((5, 3)) + np.arange(5)[:, None], 3)
    with pytest.raises(ValueError, match="same count and degree"):
        apply_resculptor(binding, points, curve, other)
    with pytest.raises(ValueError, match="re-bind"):
        apply_resculptor(binding, points[:10], curve, curve)
    with pytest.raises(ValueError, match="parameterization"):
        apply_resculptor(binding, points, curve, curve, "chordal")
    for bad in (np.nan, np.inf):
        broken = curve.points.copy()
        broken[3, 1] = bad
        for apply in (apply_resculptor, apply_resculptor_reference):
            with pytest.raises(ValueError, match="kinematic_curve has NaN or infinite"):
                apply(binding, points, curve.with_points(broken), curve)
            with pytest.raises(ValueError, match="resculpted_curve has NaN or infinite"):
                apply(binding, points, curve, curve.with_points(broken), envelope=0.0)


@pytest.mark.parametrize("degree", [1, 3])
def test_the_applys_polynomials_are_the_curve_modules(degree):
    """One compiled call makes what cubic_coefficients and _derivative_coefficients make, bit for
    bit (the bind's slopes come from those), and tells equal and unequal curves apart."""
    from nodes.algo import curve as curves
    from nodes.algo.apply import _curve_polynomials
    from nodes.algo.compiled import cubic_coefficients

    rng = np.random.default_rng(degree)
    kinematic = Curve(rng.normal(size=(7, 3)), degree)
    resculpted = kinematic.with_points(kinematic.points + rng.normal(scale=0.1, size=(7, 3)))
    ours = _curve_polynomials(kinematic, resculpted, "test")
    assert np.array_equal(ours[0], cubic_coefficients(kinematic))
    assert np.array_equal(ours[1], cubic_coefficients(resculpted))
    for padded, curve in ((ours[0], kinematic), (ours[1], resculpted)):  # the numpy version, zeros past its terms
        assert np.allclose(padded[:, :degree + 1], curves.span_coefficients_reference(curve), rtol=0, atol=1e-14)
        assert padded.shape == (7 - degree, 4, 3) and not padded[:, degree + 1:].any()
    assert np.array_equal(ours[2], curves._derivative_coefficients(cubic_coefficients(resculpted), 1))
    assert ours[3] is False
    assert _curve_polynomials(kinematic, kinematic.with_points(kinematic.points.copy()), "test")[3] is True
    nudged = kinematic.points.copy()
    nudged[6, 2] = np.nextafter(nudged[6, 2], np.inf)  # the last coordinate counts too
    assert _curve_polynomials(kinematic, kinematic.with_points(nudged), "test")[3] is False


# ---------------------------------------------------------------------------------------------
# The resculptor_apply node


def test_apply_node_deforms_passes_through_and_adds_primvars():
    from rigraph.values import Mesh
    from nodes.resculpt_nodes import ResculptorApply
    from tests.helpers import run_node

    points, faces, curve, binding = tube_binding()
    mesh = Mesh(points, faces, name="tube")
    squash = curve.with_points(curve.points * [1, 1, 0.7])
    out = run_node(ResculptorApply, mesh=mesh, binding=binding, kinematic_curve=curve, resculpted_curve=squash)["out"]
    assert np.allclose(out.points, apply_resculptor(binding, points, curve, squash))
    assert np.array_equal(out.primvars["resculptor_apply_weight"], binding.weights)
    assert np.array_equal(out.primvars["resculptor_apply_volume_weight"], binding.volume_weights)
    for off in ({"enabled": False}, {"envelope": 0.0}):
        assert run_node(ResculptorApply, mesh=mesh, binding=binding, kinematic_curve=curve,
                        resculpted_curve=squash, **off)["out"] is mesh
    half = run_node(ResculptorApply, mesh=mesh, binding=binding, kinematic_curve=curve, resculpted_curve=squash,
                    envelope=0.5, parameterization="arclength", volume_envelope=-1.0)["out"]
    assert np.allclose(half.points, apply_resculptor(binding, points, curve, squash, "arclength", 1.0, 0.5, -1.0))
    with pytest.raises(ValueError, match="resculptor apply.*re-bind"):
        run_node(ResculptorApply, mesh=Mesh(points[:10], faces[:1]), binding=binding, kinematic_curve=curve,
                 resculpted_curve=squash)
