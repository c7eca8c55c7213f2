"""The solver kinds as units (solvers/kinds.py): each names C files that exist and are guarded by
its macro, the analysis ranks the options on the target cpu's model, the figures of a design
come out of the kind's cost model, and the rest of the package stops naming kinds by string."""

from __future__ import annotations

import ast
import math
import re
from fractions import Fraction
from pathlib import Path

import pytest
from conftest import ROOT, example_dict

from fjgen.cpus import CPUS
from fjgen.design import design
from fjgen.emit import render, report_data
from fjgen.resources import resource_dir, runtime_files
from fjgen.solvers import analysis, cost, kinds
from fjgen.tune import load_config

ALL_KINDS = (*kinds.KINDS.values(), *kinds.STATE_KINDS.values())


@pytest.mark.parametrize("kind", ALL_KINDS, ids=lambda k: f"{type(k).__name__}")
def test_kind_names_files_that_exist_and_are_guarded_by_its_macro(kind):
    """Each runtime file of a kind ships with every controller, and its own file (the first)
    opens with ``#if`` on the kind's FJ_WITH_* macro; a state-row kind's rows file is guarded by
    FJ_WITH_STATE_ROWS too. Its report section is a template."""
    shipped = runtime_files()
    folder = resource_dir("runtime_c")
    guards = {}
    for name in kind.runtime_files:
        assert name in shipped
        text = (folder / name).read_text()
        guards[name] = next(line for line in text.splitlines() if line.startswith("#if"))
    assert kind.with_macro in guards[kind.runtime_files[0]]
    if kind.state_rows:
        assert "FJ_WITH_STATE_ROWS" in guards["fj_das_rows.inc"]
    for name in kind.runtime_files:  # every file a kind needs is compiled with the kind's macro
        assert kind.with_macro in guards[name] or (
            kind.base is not None and kinds.KINDS[kind.base].with_macro in guards[name]
        )
    assert (resource_dir("templates") / kind.report_section).is_file()


def test_registry_is_the_c_enum_and_the_config_choices():
    """The kinds are those of fj_joint.method (FJ_METHOD_* of fj_mpc.h, one each; a state-row
    variant keeps its box kind's) and of fj_mpc_kinds.h, and each is a value the config accepts
    for solver.method."""
    header = (resource_dir("runtime_c") / "fj_mpc.h").read_text()
    enum = re.findall(r"^#define (FJ_METHOD_\w+) \d+$", header, re.M)
    assert sorted(k.method_macro for k in kinds.KINDS.values()) == sorted(enum)
    for name, kind in kinds.STATE_KINDS.items():
        assert kind.method_macro == kinds.KINDS[name].method_macro and kind.name == name
    for kind in kinds.C_ORDER:
        assert re.search(rf"\b{kind.with_macro}\b", header)
    assert set(kinds.C_ORDER) == set(kinds.KINDS.values())
    for name in kinds.KINDS:
        data = example_dict("testbed")
        data["solver"] = {"method": name}
        assert load_config(data).solver.method == name


@pytest.mark.parametrize("cpu", list(CPUS))
@pytest.mark.parametrize("precision", ["float", "double"])
def test_on_cpu_is_the_scale_exactly(cpu, precision):
    """cost.on_cpu: ceil(n s) of the bound, and with the margin ceil(n s (1 + margin)), against
    exact rationals of the two-decimal scale (and the float product the timing test uses)."""
    scale = CPUS[cpu].model_scale.get(precision)
    for n in range(1, 40000, 97):
        got, with_margin = cost.on_cpu(n, cpu, precision), cost.on_cpu(n, cpu, precision, margin=True)
        if scale is None:
            assert got is None and with_margin is None
            continue
        s = Fraction(round(scale * 100), 100)
        assert got == math.ceil(n * s) == math.ceil(n * scale)
        assert with_margin == math.ceil(n * s * Fraction(100 + cost.MODEL_MARGIN_PERCENT, 100))
        for kind in ALL_KINDS:
            assert kind.on_cpu(n, cpu, precision) == got


class _Fake:
    """A kind that proposes one fixed option (its Cortex-M4F cost) and weighs nothing else."""

    base = None

    def __init__(self, name, m4, scale):
        self.name, self.m4, self.scale = name, m4, scale

    def tried_for(self, want):
        return True

    def scale_hundredths(self, cpu, precision):
        return self.scale

    def propose(self, ctx, want, options, ranking, notes):
        notes.append(f"{self.name}: {self.m4}")
        acc = analysis.AccuracyReport(1, 1, 0.0, 0.0, "")
        choice = analysis.SolverChoice(self.name, 1, 0, "analysis", 0, self.m4, self.m4, "")
        return analysis.Option(self, self.m4, choice, None, acc)

    def overrule(self, ctx, want, options, chosen, ranking, notes):
        return None

    def settle(self, ctx, chosen, notes):
        return chosen


class _Ctx:
    def __init__(self, cpu, precision):
        data = example_dict("testbed")
        data["precision"] = precision
        data["target"] = {"cpu": cpu}
        self.config = load_config(data)


def test_auto_ranks_on_the_target_model():
    """analysis.choose compares the options on the ranking's model: a kind the target runs at a
    lower scale wins there although its Cortex-M4F figure is higher; where the cpu has no model
    the M4F figures decide and the notes say so first."""
    a, b = _Fake("a", 1000, 100), _Fake("b", 1100, 80)  # b: 880 on this cpu, 1100 on the M4F
    ctx = _Ctx("cortex-m7", "float")
    choice, _, _ = analysis.choose(ctx, [a, b], kinds.Ranking("cortex-m7", "float", True))
    assert choice.method == "b" and choice.notes == ("a: 1000", "b: 1100")
    ctx = _Ctx("cortex-m4f", "double")
    ranking = kinds.Ranking.of(ctx.config)
    assert not ranking.model
    choice, _, _ = analysis.choose(ctx, [a, b], ranking)
    assert choice.method == "a"
    assert "ranked by the Cortex-M4F single-precision model" in choice.notes[0] and len(choice.notes) == 3


@pytest.mark.parametrize(
    ("cpu", "precision", "shared"),
    [
        ("cortex-m4f", "float", "cortex-m4f"),
        ("cortex-m33", "float", "cortex-m4f"),  # the scales are alike for every kind: one ranking
        ("cortex-m7", "float", "cortex-m4f"),
        ("cortex-m7", "double", "cortex-m7"),  # a model, which the M4F in double lacks
        ("cortex-m33", "double", "cortex-m4f"),  # no model on either: the M4F model ranks both
    ],
)
def test_auto_designs_are_shared_by_targets_that_rank_alike(cpu, precision, shared):
    data = example_dict("testbed")
    data["precision"] = precision
    data["target"] = {"cpu": cpu, "clock_hz": 100e6}
    cfg = load_config(data)
    assert kinds.ranking_cpu(cfg) == shared
    there = kinds.Ranking(shared, precision, CPUS[shared].model_scale.get(precision) is not None)
    assert kinds.Ranking.of(cfg).key() == there.key()


@pytest.fixture(scope="module")
def fgm_designs():
    """The testbed with a fixed fast gradient budget (cheap: one accuracy run), without its
    simulation section, on two cpus."""
    out = []
    for cpu in ("cortex-m7", "cortex-m33"):
        data = example_dict("testbed")
        data.pop("simulation")
        data["solver"] = {"method": "fast_gradient", "iterations": 30}
        data["target"] = {"cpu": cpu}
        out.append(design(load_config(data)))
    return out


def test_fixed_method_shares_one_design_and_keeps_its_config(fgm_designs):
    """A fixed method's design does not depend on the target: one design for both cpus, and
    ``design(c).config`` is each caller's own config (its target included)."""
    m7, m33 = fgm_designs
    assert m7.joints[0].tables is m33.joints[0].tables
    assert m7.config.target.cpu == "cortex-m7" and m33.config.target.cpu == "cortex-m33"


def test_report_figures_are_the_kinds_cost_model(fgm_designs):
    """The fast gradient tick, recomputed from the model as documented (1250 outside the solver,
    9 per multiply-add of (I - 2H/L) and 14 per move, per iteration), is the report's estimate;
    the bound adds the margin; the timing carries it to the cpu; the multiply-adds are the C
    loops' counts (shift, both affine maps, one M x M product and a projection per iteration)."""
    for des in fgm_designs:
        jd = des.joints[0]
        rj = report_data(des)
        solver = rj["joints"][0]["solver"]
        m, n = jd.moves, jd.tables.iterations
        tick = 1250 + n * (9 * m * m + 14 * m)
        assert solver["m4_instructions_costliest_tick_estimate"] == tick
        assert solver["m4_instructions_bound_estimate"] == math.ceil(Fraction(tick * 105, 100))
        scale = CPUS[des.config.target.cpu].model_scale["float"]
        assert rj["timing"]["joints"][0]["instructions"] == math.ceil(
            Fraction(solver["m4_instructions_bound_estimate"]) * Fraction(round(scale * 100), 100)
        )
        affine = (2 if jd.tables.natural else 4) * m
        shift = m * m if des.config.solver.warm_start else 0
        macs = rj["joints"][0]["multiply_adds"]
        assert macs == {
            "fast": shift + affine,
            "per_iteration": m * m + m,
            "worst": shift + 2 * affine + n * (m * m + m),
        }
        assert rj["solver"].startswith(kinds.KINDS["fast_gradient"].title)


def test_header_macros_and_report_section_follow_the_kind(fgm_designs):
    """The header defines TREE_DEPTH only for the explicit law; report.md takes the kind's rows."""
    files = render(fgm_designs[0])
    header = files["testbed.h"]
    assert not re.search(r"#define \w+_TREE_DEPTH", header) and re.search(r"_BUDGET 30\b", header)
    assert "| iteration budget | 30 (" in files["report.md"]
    assert "budget of active-set changes" not in files["report.md"]
    xt = kinds.KINDS["explicit"].header_macros(fgm_designs[0].joints[0].tables)
    assert xt == (("TREE_DEPTH", fgm_designs[0].joints[0].tables.xp_depth),)


#: String literals that name a kind outside solvers/kinds.py (ast constants equal to a kind's
#: name): 82 in the package before the kinds were units; what stays is the config's validation,
#: the bodies of tables/cost/twin the kinds delegate to, the studies' configs and report.json's
#: "explicit" key.
MAX_KIND_LITERALS = 30
#: Modules that must not name a kind at all: they ask the kind.
ASK_THE_KIND = ("design.py", "timing.py", "cli.py", "descriptor.py", "solvers/analysis.py")


def _kind_literals(path: Path) -> int:
    names = set(kinds.KINDS)
    tree = ast.parse(path.read_text())
    return sum(1 for node in ast.walk(tree) if isinstance(node, ast.Constant) and node.value in names)


def test_kind_strings_stay_in_kinds():
    package = ROOT / "codegen" / "fjgen"
    counts = {
        str(p.relative_to(package)): _kind_literals(p)
        for p in sorted(package.rglob("*.py"))
        if p.name != "kinds.py"
    }
    assert sum(counts.values()) <= MAX_KIND_LITERALS, {k: v for k, v in counts.items() if v}
    assert all(counts[name] == 0 for name in ASK_THE_KIND), {n: counts[n] for n in ASK_THE_KIND}
    quoted = re.compile("['\"](?:" + "|".join(kinds.KINDS) + ")['\"]")
    templates = {p.name: len(quoted.findall(p.read_text())) for p in (ROOT / "templates").glob("*.j2")}
    assert not any(templates.values()), templates


def test_kind_of_tables_reads_the_rows():
    """The state-row variant is the kind of tables with rows, the box kind otherwise."""
    t = type("T", (), {"method": "active_set", "sc_count": 2})()
    assert isinstance(kinds.kind_of_tables(t), kinds.StateActiveSet)
    t.sc_count = 0
    assert type(kinds.kind_of_tables(t)) is kinds.ActiveSet
