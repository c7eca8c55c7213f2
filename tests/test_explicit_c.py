"""The explicit law in the generated C: bit for bit equal to its numpy twin (step and solve_qp),
exact to the targets against the exact QP on instances drawn here, and guarded like the other
kinds. The geometry (completeness of the partition, the tree) is tested in test_explicit.py."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import EXAMPLES, example_dict, with_precision

import fjgen
from fjgen.solvers import instances, reference, tables, twin
from fjgen.studies import instances as loop_instances

#: First-move error targets of the explicit law (issue 10), with the inputs rounded to the precision.
TARGET = {"float": 1e-3, "double": 1e-9}


def _config(precision: str) -> dict:
    return with_precision(example_dict("testbed_explicit"), precision)


@pytest.mark.parametrize("precision", ["float", "double"])
def test_example_uses_the_explicit_law(precision):
    des = fjgen.design(fjgen.load_config(_config(precision)))
    jd = des.joints[0]
    assert jd.solver.method == "explicit" and jd.tables.method == "explicit"
    cert = jd.solver.explicit
    assert cert.table_bytes <= des.config.solver.max_table_bytes
    assert cert.tree_depth_max == jd.tables.xp_depth and cert.tree_nodes == jd.tables.xp_node_count


def _hostile_and_random(jd, rng: np.random.Generator, n: int) -> np.ndarray:
    lim = max(abs(jd.config.tau_m_min), abs(jd.config.tau_m_max))
    w = jd.natural_frequency
    scale = np.array([lim, lim * w, lim, lim * w, 0.3 * lim])
    mag = 10.0 ** rng.uniform(-2, 1.2, (n, 1))  # up to 15x the ranges
    return rng.uniform(-1, 1, (n, 5)) * scale * mag


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("name", ["testbed_explicit", "arm7"])
def test_step_matches_twin(build, name, precision):
    """Every tick equals the twin bit for bit: same walk, same sums in the same order."""
    ctl = build(with_precision(example_dict(name), precision))
    des = ctl.design
    assert any(jd.tables.method == "explicit" for jd in des.joints)
    twins = [des.step_twin(j) for j in range(len(des.joints))]
    rng = np.random.default_rng(3)
    inputs = np.stack([_hostile_and_random(jd, rng, 300) for jd in des.joints], axis=1)
    statuses = set()
    for row in inputs:
        extra = [rng.normal(size=len(des.joints))] if des.has_observer else []
        res = ctl.step(*row.T, *extra)
        for j, tw in enumerate(twins):
            args = list(row[j]) + ([extra[0][j]] if extra else [])
            tau_m, u, iters, status = tw.step(*args)
            assert res.status[j] == status and res.iterations[j] == iters
            np.testing.assert_array_equal(res.tau_m[j], tau_m)
            np.testing.assert_array_equal(res.u[j], u)
            if des.joints[j].tables.method == "explicit":
                statuses.add(status)
    assert statuses >= {twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED}


@pytest.mark.parametrize("precision", ["float", "double"])
def test_first_move_meets_targets(precision):
    """Random instances over ten times the analysis range and the closed loops' QPs: the law's
    first move against the exact QP solution (double precision, KKT-checked reference)."""
    des = fjgen.design(fjgen.load_config(_config(precision)))
    sets = [
        instances.random_inputs(des, 1500, seed=21, spread=15.0),
        instances.random_inputs(des, 1500, seed=22),
        loop_instances.closed_loop_inputs(des)[::3],
    ]
    worst = max(instances.first_move_errors(des, 0, s).worst for s in sets)
    assert worst <= TARGET[precision], worst


def test_solve_qp_first_move_from_the_law(build):
    """solve_qp with bounds of the configured width: the first move from the law (equal to the
    twin bit for bit, exact to the target); other widths: the active set's exact solution."""
    ctl = build(_config("double"))
    des = ctl.design
    jd = des.joints[0]
    rng = np.random.default_rng(8)
    for k in range(200):
        x = rng.uniform(-1, 1, 2) * [150, 150 * jd.natural_frequency]
        xd = rng.uniform(-1, 1, 2) * [150, 150 * jd.natural_frequency]
        a = rng.uniform(-30, 30)
        width = 200.0 if k % 2 else 150.0
        lo, hi = -100.0 + a, -100.0 + width + a
        u, _, status = ctl.solve_qp_full(x, xd, lo, hi, 0)
        exact = reference.solve_box_qp(
            jd.H, jd.G_x @ x + jd.G_r @ xd, np.full(jd.moves, lo), np.full(jd.moves, hi)
        )
        assert abs(u[0] - exact[0]) <= 1e-8, (k, u[0], exact[0])
        tw, _ = twin.solve(jd.tables, x, xd, lo, hi, np.zeros(jd.moves))
        np.testing.assert_array_equal(u[: jd.moves], tw)


def test_guards_hold(build):
    """Hostile inputs: NaN and infinities give BAD_INPUT and 0 Nm; 1e30 stays within limits."""
    ctl = build(_config("float"))
    for bad in (np.nan, np.inf, -np.inf):
        res = ctl.step([bad], [0.0], [0.0], [0.0], [0.0])
        assert res.status[0] == twin.STATUS_BAD_INPUT and res.tau_m[0] == 0.0
    for big in (1e30, -1e30, 3e38):
        res = ctl.step([big], [-big], [0.0], [big], [0.0])
        assert np.isfinite(res.tau_m[0]) and -100.0 <= res.tau_m[0] <= 100.0


def _laws_with_shared_gradients(rng: np.random.Generator, grads: int, laws: int, d: int) -> np.ndarray:
    g = rng.normal(size=(grads, d))
    pick = np.concatenate([np.arange(grads), rng.integers(0, grads, laws - grads)])
    return np.column_stack([g[pick], rng.normal(size=laws)])


@pytest.mark.parametrize(("grads", "width"), [(40, 1), (256, 1), (257, 2), (300, 2)])
def test_law_gradients_stored_once(grads, width):
    """Each distinct gradient once, every law rebuilt bit for bit from its index and offset (the
    way the C walk reads them, :meth:`SolverTables.xp_law`); one index byte up to 256 gradients,
    two past."""
    rng = np.random.default_rng(grads)
    laws = _laws_with_shared_gradients(rng, grads, grads + 37, 3)
    g, index, w = tables.law_gradients(laws)
    assert w == width and index.dtype == np.uint8 and len(index) == width * len(laws)
    assert len(g) == grads == len(np.unique(laws[:, :3], axis=0))
    des = fjgen.design(fjgen.load_config(_config("double")))
    t = replace(des.joints[0].tables, xp_grads=g, xp_offsets=laws[:, 3].copy(), xp_law_grad=index,
                xp_grad_bytes=w)
    for law, row in enumerate(laws):
        k, k0 = t.xp_law(law)
        assert k.tobytes() == row[:3].tobytes() and k0 == row[3]


def test_example_laws_share_gradients():
    """testbed_explicit: its laws (of the tree's leaves) hold fewer gradients than laws, each law
    rebuilt exactly from the gradient table equals the walk's law (twin), and the certificate's
    table bytes count the shared tables."""
    des = fjgen.design(fjgen.load_config(_config("float")))
    t = des.joints[0].tables
    assert t.xp_grads is not None and t.xp_planes is not None and t.xp_nodes is not None
    assert len(t.xp_grads) < t.xp_law_count and len(np.unique(t.xp_grads, axis=0)) == len(t.xp_grads)
    d, real = t.xp_dim, t.dtype.itemsize
    half = 0 if t.xp_half is None else d * real
    expect = (len(t.xp_planes) + len(t.xp_grads)) * d * real + t.xp_law_count * (real + t.xp_grad_bytes)
    assert des.joints[0].solver.explicit.table_bytes == expect + 4 * len(t.xp_nodes) + half
    assert len(t.xp_nodes) == t.xp_node_count and t.xp_node_words == 1


def test_two_byte_gradient_index_in_c(build, monkeypatch):
    """The C walk's two-byte gradient index (used past 256 gradients, which no example reaches):
    testbed_explicit with its indices written in two bytes gives every tick bit for bit what the
    one-byte build and the twin give."""
    one = build(_config("double"))
    plain = tables.law_gradients

    def wide(laws: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        g, index, w = plain(laws)
        assert w == 1
        out = np.zeros(2 * len(index), np.uint8)
        out[0::2] = index
        return g, out, 2

    monkeypatch.setattr(tables, "law_gradients", wide)
    data = _config("double")
    data["name"] = "testbed_explicit_wide_index"  # a design and build of its own
    two = build(data)
    assert two.design.joints[0].tables.xp_grad_bytes == 2
    tw = two.design.step_twin(0)
    rng = np.random.default_rng(11)
    for row in _hostile_and_random(one.design.joints[0], rng, 300):
        a = one.step(*row[:, None])
        b = two.step(*row[:, None])
        np.testing.assert_array_equal(a.tau_m, b.tau_m)
        assert a.status[0] == b.status[0]
        tau_m, _, _, status = tw.step(*row)
        np.testing.assert_array_equal(b.tau_m[0], tau_m)
        assert b.status[0] == status


def test_two_word_nodes_in_c(build, monkeypatch):
    """The tree format of two 32-bit words per node (a 64-bit word, for trees whose plane index
    and child codes do not fit 32 bits, which no example reaches): testbed_explicit with the
    compact word lowered to 16 bits takes it, and every tick equals bit for bit what the one-word
    build and the twin give; the table bytes count two words per node."""
    one = build(_config("float"))
    monkeypatch.setattr(tables, "NODE_WORD_BITS", 16)
    data = _config("float")
    data["name"] = "testbed_explicit_two_word_nodes"  # a design and build of its own
    two = build(data)
    t1, t2 = one.design.joints[0].tables, two.design.joints[0].tables
    assert t1.xp_node_words == 1 and t2.xp_node_words == 2
    assert t2.xp_node_count == t1.xp_node_count and len(t2.xp_nodes) == 2 * len(t1.xp_nodes)
    assert [t2.xp_node(k) for k in range(t2.xp_node_count)] == [int(w) for w in t1.xp_nodes]
    c1, c2 = one.design.joints[0].solver.explicit, two.design.joints[0].solver.explicit
    assert c2.table_bytes - c1.table_bytes == 4 * t1.xp_node_count
    tw = two.design.step_twin(0)
    rng = np.random.default_rng(12)
    for row in _hostile_and_random(one.design.joints[0], rng, 300):
        a = one.step(*row[:, None])
        b = two.step(*row[:, None])
        np.testing.assert_array_equal(a.tau_m, b.tau_m)
        assert a.status[0] == b.status[0]
        tau_m, _, _, status = tw.step(*row)
        np.testing.assert_array_equal(b.tau_m[0], tau_m)
        assert b.status[0] == status


def test_example_file_is_listed():
    assert (EXAMPLES / "testbed_explicit.yaml").is_file()


@pytest.mark.qemu
def test_certificate_holds_on_qemu(tmp_path):
    """The certified worst case (the deepest path of the tree, cost model) against QEMU -icount
    counts on the deepest leaf's inputs and on random instances; the target's tau_m equals the
    host twin's bit for bit."""
    from conftest import missing_system_tool

    from fjgen.target import INSTALL_HINT, build_and_run_target, missing_tools

    missing = missing_tools()
    if missing:
        missing_system_tool(f"not run: {', '.join(missing)} missing; install with: {INSTALL_HINT}")
    cfg = fjgen.load_config(EXAMPLES / "testbed_explicit.yaml")
    des = fjgen.design(cfg)
    cert = des.joints[0].solver.explicit
    deep = np.zeros((2, 6, 1))
    deep[0, 0, 0], deep[0, 1, 0], deep[0, 4, 0] = cert.deepest_theta  # (e_tau, e_tau_dot, c)
    deep[1] = -deep[0]  # its mirror image: the same path after the mirroring of symmetric limits
    sets = {"deepest": deep, "random": instances.random_inputs(des, 200, seed=5, spread=4.0)}
    most = {}
    for name, inputs in sets.items():
        r = build_and_run_target(cfg, tmp_path / name, instances=inputs)
        assert r.passed, r.output
        assert r.instances is not None and r.instances["max_dev"] == 0.0
        assert 0 < r.instances["instr_max"] <= cert.certified_m4_instructions, (name, r.instances)
        most[name] = r.instances["instr_max"]
    # the certificate is not loose on the deepest path (within 20 %)
    assert most["deepest"] >= 0.8 * cert.certified_m4_instructions


@pytest.mark.qemu
def test_two_word_certificate_holds_on_qemu(tmp_path, monkeypatch):
    """The certificate of the two-word node format (cost model with its per-node surcharge)
    against the QEMU -icount count of testbed_explicit forced into it, on its deepest leaf and
    its mirror image."""
    from conftest import missing_system_tool

    from fjgen.target import INSTALL_HINT, build_and_run_target, missing_tools

    missing = missing_tools()
    if missing:
        missing_system_tool(f"not run: {', '.join(missing)} missing; install with: {INSTALL_HINT}")
    monkeypatch.setattr(tables, "NODE_WORD_BITS", 16)
    data = example_dict("testbed_explicit")
    data["name"] = "testbed_explicit_wide_qemu"  # a design of its own
    cfg = fjgen.load_config(data)
    des = fjgen.design(cfg)
    assert des.joints[0].tables.xp_node_words == 2
    cert = des.joints[0].solver.explicit
    deep = np.zeros((2, 6, 1))
    deep[0, 0, 0], deep[0, 1, 0], deep[0, 4, 0] = cert.deepest_theta
    deep[1] = -deep[0]
    r = build_and_run_target(cfg, tmp_path, instances=deep)
    assert r.passed, r.output
    assert r.instances is not None and r.instances["max_dev"] == 0.0
    assert 0.8 * cert.certified_m4_instructions <= r.instances["instr_max"] <= cert.certified_m4_instructions
