"""The named state layout: offsets, packing and reading, composition, and every built-in
model's layout against its state vector."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax.dynamics import STEP_STATE
from ctr_jax.models.planar import PLANAR_STATE
from ctr_jax.models.rod import ROD_STATE
from ctr_jax.robot_files import builtin_robots

ROD = cj.StateLayout(p=3, R=9, n=3, m=3)


def _state(layout, *lead):
    """A state (or batch of states) whose entries are their own indices."""
    return jnp.broadcast_to(jnp.arange(float(layout.size)), (*lead, layout.size))


# --- the layout itself ---------------------------------------------------------------------


def test_offsets_sizes_and_slices():
    assert ROD.size == 18
    assert ROD.names == ("p", "R", "n", "m")
    assert ROD.sizes == (3, 9, 3, 3)
    assert [ROD.offset(k) for k in ROD.names] == [0, 3, 12, 15], "block offsets"
    assert ROD.slice("R") == slice(3, 12)
    assert ROD.slice("m") == slice(15, 18)
    assert ROD.span("n", "m") == slice(12, 18), "the wrench [n; m]"
    assert ROD.span("p", "R") == slice(0, 12)
    assert "n" in ROD and "x" not in ROD
    with pytest.raises(ValueError, match="comes before"):
        ROD.span("m", "n")


def test_empty_blocks_and_bad_sizes():
    layout = cj.StateLayout(a=2, empty=0, b=1)
    assert layout.size == 3 and layout.slice("empty") == slice(2, 2)
    assert layout.get(jnp.arange(3.0), "empty").shape == (0,)
    with pytest.raises(ValueError, match="'a' has size -1"):
        cj.StateLayout(a=-1)
    with pytest.raises(TypeError, match="'a' has size 1.5"):
        cj.StateLayout(a=1.5)


def test_unknown_name_is_named():
    with pytest.raises(ValueError, match=r"no block 'x' \(blocks: p, R, n, m\)"):
        ROD.slice("x")
    with pytest.raises(ValueError, match="no block 'x'"):
        ROD.get(jnp.zeros(18), "x")


def test_static_data_not_a_pytree():
    same = cj.StateLayout(p=3, R=9, n=3, m=3)
    assert same == ROD and hash(same) == hash(ROD)
    assert cj.StateLayout(p=3, R=9, m=3, n=3) != ROD, "order is part of the layout"
    assert cj.StateLayout(p=3, R=9, n=3, m=2) != ROD
    assert jax.tree.leaves(ROD) == [ROD], "a layout is a leaf, not a container"
    assert repr(ROD) == "StateLayout(p=3, R=9, n=3, m=3)"

    class Holder(eqx.Module):
        scale: jax.Array
        layout: cj.StateLayout = eqx.field(static=True)

    @eqx.filter_jit
    def moment(holder, y):
        return holder.scale * holder.layout.get(y, "m")

    holder = Holder(jnp.asarray(2.0), ROD)
    assert np.array_equal(moment(holder, jnp.arange(18.0)), [30.0, 32.0, 34.0])


# --- reading and writing -------------------------------------------------------------------


@pytest.mark.parametrize("lead", [(), (4,), (2, 5)])
def test_pack_then_get_round_trips(lead):
    blocks = {
        name: jnp.broadcast_to(jnp.arange(float(size)) + 10.0 * i, (*lead, size))
        for i, (name, size) in enumerate(zip(ROD.names, ROD.sizes))
    }
    # Keyword order does not matter: the layout orders the blocks.
    y = ROD.pack(**dict(reversed(list(blocks.items()))))
    assert y.shape == (*lead, 18)
    for name in ROD.names:
        assert np.array_equal(ROD.get(y, name), blocks[name]), f"block {name}"
    R = ROD.get(y, "R", shape=(3, 3))
    assert R.shape == (*lead, 3, 3)
    assert np.array_equal(R.reshape(*lead, 9), blocks["R"]), "R row-major"
    assert np.array_equal(y[..., 3:12], blocks["R"]), "R at offsets 3..11"


def test_pack_refuses_wrong_names_and_sizes():
    good = dict(p=jnp.zeros(3), R=jnp.zeros(9), n=jnp.zeros(3), m=jnp.zeros(3))
    with pytest.raises(ValueError, match="missing 'm'"):
        ROD.pack(p=good["p"], R=good["R"], n=good["n"])
    with pytest.raises(ValueError, match="unknown 'w'"):
        ROD.pack(**good, w=jnp.zeros(3))
    with pytest.raises(ValueError, match="missing 'm'; unknown 'w'"):
        ROD.pack(p=good["p"], R=good["R"], n=good["n"], w=jnp.zeros(3))
    with pytest.raises(ValueError,
                       match=r"block 'R' must have trailing size 9, got shape \(3, 3\)"):
        ROD.pack(**{**good, "R": jnp.eye(3)})
    with pytest.raises(ValueError, match=r"block 'n' must have trailing size 3, got shape \(\)"):
        ROD.pack(**{**good, "n": jnp.zeros(())})
    with pytest.raises(ValueError, match="block 'm' has leading axes"):
        ROD.pack(**{**good, "m": jnp.zeros((2, 3))})


def test_get_shape_and_rows():
    y = jnp.arange(18.0)
    with pytest.raises(ValueError, match="block 'n' has 3 entries"):
        ROD.get(y, "n", shape=(2, 2))
    rows = [y[i] for i in range(18)]
    assert ROD.get(rows, "n") == rows[12:15], "a list of rows gives the block's rows"


def test_set_add_replace():
    y = _state(ROD, 2)
    force = jnp.array([1.0, 2.0, 3.0])
    moment = jnp.array([[4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    added = ROD.add(y, n=-force, m=moment)
    assert np.array_equal(added, y.at[:, 12:15].add(-force).at[:, 15:18].add(moment))
    assert np.array_equal(ROD.add(y, p=1.0), y.at[:, :3].add(1.0)), "a scalar broadcasts"
    put = ROD.set(y, m=moment)
    assert np.array_equal(put, y.at[:, 15:18].set(moment))
    force2 = jnp.broadcast_to(force, (2, 3))
    assert np.array_equal(ROD.replace(y, n=force2, p=force2),
                          y.at[:, 12:15].set(force2).at[:, :3].set(force2))
    assert np.array_equal(ROD.replace(y), y)
    with pytest.raises(ValueError, match="block 'n' must have trailing size 3"):
        ROD.add(y, n=jnp.zeros(2))
    with pytest.raises(ValueError, match="leading axes"):
        ROD.replace(y, n=force)


def test_reads_are_static_slices():
    """Inside a vector field a block read is a slice (no gather, no dynamic index), a
    pack one concatenation."""
    def kernel(y):
        R = ROD.get(y, "R", shape=(3, 3))
        return ROD.pack(p=R[:, 2], R=R.reshape(9), n=ROD.get(y, "n"), m=ROD.get(y, "m"))

    jaxpr = jax.make_jaxpr(kernel)(jnp.zeros(18))
    primitives = {str(e.primitive) for e in jaxpr.eqns}
    assert primitives <= {"slice", "reshape", "squeeze", "concatenate"}, primitives
    assert sum(str(e.primitive) == "concatenate" for e in jaxpr.eqns) == 1


def test_extended_composes():
    step = ROD.extended(q=3, omega=3, z=1)
    assert step.names == ("p", "R", "n", "m", "q", "omega", "z")
    assert step.size == 25
    assert [step.offset(k) for k in ("q", "omega", "z")] == [18, 21, 24]
    for name in ROD.names:
        assert step.slice(name) == ROD.slice(name), f"{name} keeps its offset"
    assert STEP_STATE == step, "the dynamic time step's state is the rod's extended"
    with pytest.raises(ValueError, match="already has the blocks 'n'"):
        ROD.extended(n=3)


# --- the built-in models ----------------------------------------------------------------


def _builtin_models():
    out = {}
    for name in builtin_robots():
        model = cj.load_robot(name)
        out[name] = model
        if isinstance(model, cj.LoadedConcentricTubeRobot):
            if isinstance(model, cj.ConcentricTendonRobot):
                out[f"{name} (tubes)"] = model.tubes_model
            else:
                out[f"{name} (curvature form)"] = model.with_formulation("curvature")
                out[f"{name} (free space)"] = model.free_space()
        if isinstance(model, cj.TendonRobot):
            out[f"{name} (point moment)"] = model.with_tendon_model("point_moment")
    return out


BUILTIN = _builtin_models()


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_builtin_layout_is_the_state(name):
    model = BUILTIN[name]
    layout = model.state_layout
    assert layout.size == model.num_states, "layout size = num_states"
    q = model.default_actuation()
    load = cj.Load()
    y0 = model.initial_state(model.initial_guess(q, load), q, load)
    assert y0.shape == (layout.size,), "the initial state has the layout's size"
    p, R = model.pose(y0)
    if "p" in layout:
        assert np.array_equal(layout.get(y0, "p"), p), "pose reads the p block"


def test_concentric_layouts_by_number_of_tubes():
    loaded = cj.load_robot("table5_1")
    n = loaded.num_tubes
    assert loaded.state_layout.size == 16 + 4 * n, "loaded model: 16 + 4n states"
    assert loaded.free_space().state_layout.size == 11 + 4 * n, "free space: 11 + 4n"
    assert loaded.state_layout.names == ("p", "R", "n", "bending", "tau", "cos", "sin",
                                         "exposed")
    assert loaded.state_layout.slice("tau") == slice(17, 17 + n)
    assert loaded.free_space().state_layout.slice("cos") == slice(12, 12 + n)
    assert loaded.state_layout.slice("exposed") == slice(17 + 3 * n, 16 + 4 * n)
    hybrid = cj.load_robot("concentric_tendon")
    assert hybrid.state_layout == hybrid.tubes_model.state_layout, (
        "the hybrid robot's state is its tubes' loaded state"
    )


def test_tendon_robot_shares_the_rod_layout():
    tendon = cj.load_robot("tendon_prototype")
    assert tendon.state_layout is ROD_STATE, "the tendon robot reuses the rod's layout"
    assert tendon.backbone.state_layout is ROD_STATE
    assert ROD_STATE == ROD
    assert PLANAR_STATE.names == ("x", "y", "theta", "u")


def test_solution_read_by_the_layout():
    """The layout's blocks of a solution are the solution's outputs."""
    rod = cj.Rod.from_material(0.3, 1e-3, 60e9, poisson_ratio=0.3)
    sol = cj.solve(rod, load=cj.Load(tip_force=(0.01, 0.0, 0.0)))
    assert bool(sol.converged)
    layout = rod.state_layout
    assert np.array_equal(layout.get(sol.states, "p"), sol.position)
    assert np.array_equal(layout.get(sol.states, "R", shape=(3, 3)), sol.rotation)
    n_tip = layout.get(sol.states, "n")[-1]
    assert np.allclose(n_tip, [0.01, 0.0, 0.0], atol=1e-12), "tip force n(l) = F"
    n0, m0 = layout.get(sol.states, "n")[0], layout.get(sol.states, "m")[0]
    assert np.allclose(jnp.concatenate([n0, m0]), sol.unknowns), "unknowns = [n(0); m(0)]"
