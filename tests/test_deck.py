"""Deck schema, TOML loading, includes, overrides, validation errors and derived numbers."""

from __future__ import annotations

import math
import tomllib

import pytest

from sootdem_cli.deck import schema
from sootdem_cli.deck.derived import format_report, particle_mass, stability_report
from sootdem_cli.deck.load import load_deck, parse_override
from sootdem_cli import spec
from sootdem_cli.engine import params
from sootdem_cli.engine.effects.neck import BOND_NAMES, energy_convention
from sootdem_cli.errors import DeckError

BASE = """\
mode = "restructure"

[run]
dt = 5e-14
t_tot = 5e-10
n_dumps = 10

[aggregate]
path = "agg.vtk"

[coating]
f_coat_max = 1e-11
f_coat_cutoff = 5.6e-8
"""


@pytest.fixture
def deck_dir(tmp_path):
    (tmp_path / "agg.vtk").write_text("")
    return tmp_path


def write(folder, name, text):
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def error_of(path, overrides=(), **kw) -> DeckError:
    with pytest.raises(DeckError) as info:
        load_deck(path, overrides, **kw)
    return info.value


# --- schema ---------------------------------------------------------------------------------------------

def test_every_default_satisfies_its_own_type_range_and_choices():
    py_types = {"real": float, "int": int, "str": str, "bool": bool, "path": str, "list": list}
    for p in schema.all_params():
        assert p.type in spec.TYPES, p.key
        assert all(m == "*" or m in schema.MODES for m in p.modes), p.key
        if p.default is None or p.default is spec.REQUIRED:
            continue
        assert type(p.default) is py_types[p.type], p.key
        if p.range is not None:
            assert p.range.contains(p.default), p.key
        if p.choices is not None:
            assert p.default in p.choices, p.key
    # Its default follows model.physics (the loader fills "true" for the corrected physics).
    assert schema.param("neck", "energy_convention").default is None
    assert energy_convention({"neck": {}}) == "true"
    assert schema.param("neck", "energy_convention").choices == ("true", "reference")


def test_tables_and_aliases_are_consistent():
    for t in schema.TABLES.values():
        assert all(m in schema.MODES for m in t.required_in), t.name
        assert all(p.table == t.name for p in t.params.values())
    assert set(schema.EFFECT_TABLES) == {"contact", "neck", "vdw", "coating", "substrate", "tip", "anchor"}
    # An effect table is never created for a mode: its absence means the effect is not in the scene.
    for name in schema.EFFECT_TABLES:
        assert schema.TABLES[name].required_in == (), name
    for name in ("deposition", "aggregation", "afm_necking_fraction", "afm_breaking_necks", "restructuring",
                 "restructuring_breaking_necks", "restructuring_breaking_necks_sphere_force",
                 "restructuring_breaking_necks_fa_force", "anchored_restructuring", "mechanics_testing",
                 "tensile_deformation", "gui_restructuring", "gui_restructuring_breaking", "gui_aggregation",
                 "gui_deposition", "gui_anchored_restructuring"):
        mode, variant = schema.MODE_ALIASES[name]
        assert mode in schema.MODES and variant == name
    assert schema.MODE_ALIASES["tensile_deformation"][0] == "neck"
    assert "aggregate" not in [t.name for t in schema.TABLES.values() if "generate" in t.required_in]


def test_architecture_keys_are_in_the_schema():
    for key in ("run.dt run.t_tot run.n_dumps run.rng_seed run.r_verlet run.neighbor_update_period run.skin "
                "run.threads run.dt_check material.rho material.r_part aggregate.path aggregate.type "
                "aggregate.units neck.d_crit neck.frac_necks neck.necks_path neck.break_n_necks neck.cycles "
                "neck.remove_gaps neck.strengths neck.mean_neck_radius neck.std_neck_radius "
                "neck.neck_strength_constant neck.e_mean neck.e_stdev neck.psi_n neck.psi_o vdw.A vdw.h0 "
                "vdw.cutoff coating.f_coat_max coating.f_coat_cutoff coating.f_coat_drop_rate coating.model "
                "coating.drag_coefficient coating.wet_substrate substrate.size substrate.A substrate.h0 "
                "tip.A tip.h0 tip.v_afm tip.t_reversal tip.omega_trans tip.n_force_pts tip.reversal_sharpness "
                "output.vtu output.h5 output.checkpoint_every output.frames generate.n_part deposit.lift "
                "deform.applied_force_magnitude afm.target restructure.steady_tol").split():
        table, name = key.split(".")
        assert name in schema.TABLES[table].params, key
    for table in ("contact", "substrate", "tip"):
        assert set(params.FRICTION_KEYS) <= set(schema.TABLES[table].params)
    assert set(BOND_NAMES) <= set(schema.TABLES["neck"].params)
    assert schema.param("tip", "A").default == 1e-18
    assert schema.param("contact", "gamma_r").default == 2.5e-10


def test_params_table_and_markdown():
    keys = [p.key for p in schema.params_table("restructure")]
    assert "contact.k_n" in keys and "coating.f_coat_max" in keys and "restructure.steady_tol" in keys
    assert not any(k.startswith(("tip.", "deposit.", "generate.")) for k in keys)
    assert [p.key for p in schema.params_table("afm_breaking_necks")] == [p.key for p in schema.params_table("afm")]
    text = schema.render_markdown("restructure")
    assert "| `k_n` | real | N/m |" in text
    assert "[tip]" not in text
    assert "[tip]" in schema.render_markdown()
    header = next(line for line in text.splitlines() if line.startswith("## [contact]"))
    assert header.endswith("(effect)") and "always present" not in header
    assert "(always present)" in next(line for line in text.splitlines() if line.startswith("## [run]"))
    assert "never created" in text and "set a stiffness or Hamaker constant to 0" not in text
    with pytest.raises(KeyError):
        schema.params_table("nonsense")


# --- loading --------------------------------------------------------------------------------------------

def test_minimal_deck_fills_defaults(deck_dir):
    deck = load_deck(write(deck_dir, "d.toml", BASE))
    assert deck.mode == "restructure" and deck.variant is None
    assert deck.path == deck_dir / "d.toml"
    # Settings tables are created; of the effect tables only the one the deck declares exists.
    assert set(deck.tables) == {"run", "material", "aggregate", "coating", "restructure", "output", "model"}
    assert deck.effects == ["coating"]
    assert deck.has("coating") and not deck.has("substrate") and not deck.has("tip")
    assert not deck.has("contact") and not deck.has("neck") and not deck.has("vdw")
    assert deck.get("contact", "k_n") is None and deck.source("contact", "k_n") is None
    assert deck.source("run", "dt") == str(deck_dir / "d.toml")
    assert deck.get("aggregate", "path") == str(deck_dir / "agg.vtk")
    assert deck.get("aggregate", "type") == "vtk" and deck.get("aggregate", "units") == "r_part"
    assert deck.get("coating", "f_coat_drop_rate") == pytest.approx(10 / 5.6e-8)
    assert deck.get("run", "skin") == pytest.approx(0.2 * 14e-9)
    assert deck.get("restructure", "coordination_gap") == pytest.approx(1.4e-9)
    assert deck.n_steps == 10000
    assert deck.warnings == []


def test_empty_effect_tables_switch_effects_on_with_defaults(deck_dir):
    deck = load_deck(write(deck_dir, "d.toml", BASE + "[contact]\n[neck]\n[vdw]\n"))
    assert deck.effects == ["contact", "neck", "vdw", "coating"]
    assert deck.get("contact", "k_n") == 1e4 and isinstance(deck.get("contact", "k_n"), float)
    assert deck.source("contact", "k_n") == "default"
    assert deck.get("vdw", "A") == 1e-19 and deck.get("vdw", "h0") == 1e-9
    assert deck.get("neck", "frac_necks") is None and "frac_necks" not in deck.tables["neck"]
    assert deck.get("neck", "frac_necks", 1.0) == 1.0
    assert deck.get("neck", "energy_convention") == "true"     # TOML decks: the true elastic energy
    assert deck.warnings == []


def test_absent_vdw_means_no_van_der_waals(deck_dir):
    deck = load_deck(write(deck_dir, "d.toml", BASE + "[contact]\n[neck]\n"), ["run.r_verlet=7e-8"])
    assert "vdw" not in deck.tables and not deck.has("vdw") and "vdw" not in deck.effects
    assert deck.get("vdw", "A") is None and deck.get("vdw", "cutoff") is None   # no derived cutoff either
    assert "vdw" not in deck.to_dict()
    for mode in schema.MODES:   # in no mode is any effect table created
        text = BASE.replace('"restructure"', f'"{mode}"').split("[coating]")[0]
        if mode == "generate":
            text = text.replace('[aggregate]\npath = "agg.vtk"\n', "") + "[generate]\nn_part = 5\nbox_size = 3e-7\n"
        d = load_deck(write(deck_dir, f"{mode}.toml", text))
        assert d.effects == [] and not any(d.has(t) for t in schema.EFFECT_TABLES), mode


def test_toml_int_is_accepted_as_real_and_kept_as_float(deck_dir):
    deck = load_deck(write(deck_dir, "d.toml", BASE + "\n[contact]\nk_n = 20000\n"))
    assert deck.get("contact", "k_n") == 20000.0 and isinstance(deck.get("contact", "k_n"), float)
    assert deck.source("contact", "k_n") == str(deck_dir / "d.toml")


@pytest.mark.parametrize("snippet, key, words", [
    ("[output]\nframes = 2.0\n", "output.frames", "integer"),
    ("[output]\nframes = true\n", "output.frames", "integer"),
    ("[contact]\nk_n = true\n", "contact.k_n", "real"),
    ("[contact]\nk_n = \"stiff\"\n", "contact.k_n", "real"),
    ("[output]\nvtu = 1\n", "output.vtu", "true or false"),
    ("[neck]\ncycles = 3\n", "neck.cycles", "string"),
    ("[contact]\nk_n = nan\n", "contact.k_n", "finite"),
])
def test_wrong_types(deck_dir, snippet, key, words):
    err = error_of(write(deck_dir, "d.toml", BASE + snippet))
    assert err.key == key and words in err.detail
    assert err.file == str(deck_dir / "d.toml")
    assert err.line is not None


@pytest.mark.parametrize("snippet, key", [
    ("[contact]\nk_n = -1.0\n", "contact.k_n"),
    ("[neck]\nfrac_necks = 1.5\n", "neck.frac_necks"),
    ("[material]\nrho = 0\n", "material.rho"),
    ("[contact]\nphi_t = 1.2\n", "contact.phi_t"),
    ("[output]\nframes = 0\n", "output.frames"),
    ("[neck]\ncycles = \"sometimes\"\n", "neck.cycles"),
])
def test_out_of_range(deck_dir, snippet, key):
    err = error_of(write(deck_dir, "d.toml", BASE + snippet))
    assert err.key == key
    assert str(deck_dir / "d.toml") in str(err)


def test_run_dt_must_be_positive(deck_dir):
    err = error_of(write(deck_dir, "d.toml", BASE.replace("dt = 5e-14", "dt = -5e-14")))
    assert err.key == "run.dt" and "out of range" in err.detail and err.line == 4


@pytest.mark.parametrize("snippet, key, hint", [
    ("[contact]\nk_nn = 1.0\n", "contact.k_nn", "contact.k_n"),
    ("[vdw]\nrho = 1700.0\n", "vdw.rho", "material.rho"),
    ("[substrate]\nk_n_substrate = 1.0\n", "substrate.k_n_substrate", "substrate.k_n"),
    ("[contcat]\nk_n = 1.0\n", "contcat", "[contact]"),
    ("dt = 1.0\n", "dt", "run.dt"),
])
def test_unknown_keys_suggest(deck_dir, snippet, key, hint):
    text = BASE + snippet if snippet.startswith("[") else snippet + BASE
    err = error_of(write(deck_dir, "d.toml", text))
    assert err.key == key
    assert hint in err.fix


def test_missing_required_key_and_table(deck_dir):
    err = error_of(write(deck_dir, "d.toml", BASE.replace("dt = 5e-14\n", "")))
    assert err.key == "run.dt" and "missing" in err.detail and err.file == str(deck_dir / "d.toml")
    err = error_of(write(deck_dir, "e.toml", BASE.replace('[aggregate]\npath = "agg.vtk"\n', "")))
    assert err.key == "aggregate.path"
    err = error_of(write(deck_dir, "g.toml", 'mode = "generate"\n[run]\ndt = 1e-13\nt_tot = 1e-9\n'))
    assert err.key == "generate.n_part"


def test_mutually_exclusive_and_dependent_neck_keys(deck_dir):
    write(deck_dir, "necks.vtk", "")
    cases = [
        ('[neck]\nfrac_necks = 0.5\nnecks_path = "necks.vtk"\n', "neck.frac_necks", "mutually exclusive"),
        ("[neck]\nbreak_n_necks = 3\n", "neck.break_n_necks", "necks_path"),
        ('[neck]\nstrengths = "radius"\nmean_neck_radius = 5e-9\n', "neck.std_neck_radius", "radius"),
        ('[neck]\nstrengths = "energy"\ne_mean = 5e-19\n', "neck.e_stdev", "energy"),
        ("[neck]\ne_mean = 5e-19\ne_stdev = 1e-19\n", "neck.e_mean", "only used"),
    ]
    for i, (snippet, key, words) in enumerate(cases):
        err = error_of(write(deck_dir, f"n{i}.toml", BASE + snippet))
        assert err.key == key, snippet
        assert words in str(err), snippet
    deck = load_deck(write(deck_dir, "ok.toml", BASE + '[neck]\nnecks_path = "necks.vtk"\nbreak_n_necks = 2\n'
                                                    'strengths = "file"\n'))
    assert deck.get("neck", "necks_path") == str(deck_dir / "necks.vtk")
    deck = load_deck(write(deck_dir, "ok2.toml", BASE + '[neck]\nstrengths = "radius"\nmean_neck_radius = 5e-9\n'
                                                     'std_neck_radius = 1e-9\nneck_strength_constant = 0.1\n'))
    assert deck.get("neck", "strengths") == "radius"


def test_missing_files(deck_dir):
    err = error_of(write(deck_dir, "d.toml", BASE.replace("agg.vtk", "nowhere.vtk")))
    assert err.key == "aggregate.path" and "not found" in err.detail
    err = error_of(write(deck_dir, "e.toml", BASE + '[neck]\nnecks_path = "gone.vtk"\n'))
    assert err.key == "neck.necks_path"
    deck = load_deck(deck_dir / "e.toml", check_files=False)
    assert deck.get("neck", "necks_path") == str(deck_dir / "gone.vtk")


def test_malformed_toml_reports_line(deck_dir):
    err = error_of(write(deck_dir, "d.toml", BASE + "\n[vdw]\nA = = 1\n"))
    assert err.line == BASE.count("\n") + 3
    assert "malformed TOML" in err.detail and err.file == str(deck_dir / "d.toml")


def test_mode_errors_and_aliases(deck_dir):
    err = error_of(write(deck_dir, "a.toml", BASE.replace('mode = "restructure"\n', "")))
    assert err.key == "mode" and "no `mode`" in err.detail
    err = error_of(write(deck_dir, "b.toml", BASE.replace('"restructure"', '"restructur"')))
    assert err.key == "mode" and "'restructure'" in err.fix
    deck = load_deck(write(deck_dir, "c.toml", BASE.replace('"restructure"', '"restructuring_breaking_necks"')
                           + '[neck]\nstrengths = "energy"\ne_mean = 5e-19\ne_stdev = 1e-19\n'))
    assert deck.mode == "restructure" and deck.variant == "restructuring_breaking_necks"
    err = error_of(write(deck_dir, "d.toml", BASE + ""), overrides=["variant=afm_breaking_necks"])
    assert err.key == "variant"
    err = error_of(write(deck_dir, "e.toml", "mode = 3\n" + BASE.split("\n", 1)[1]))
    assert err.key == "mode"


def test_unknown_uncovered_mode_table_warns(deck_dir):
    deck = load_deck(write(deck_dir, "d.toml", BASE + "[deposit]\nvz0 = 2.0\n[tip]\n"))
    assert any("[deposit]" in w for w in deck.warnings)
    assert any("[tip]" in w for w in deck.warnings)


# --- includes -------------------------------------------------------------------------------------------

def test_includes_nested_priority_and_relative_paths(deck_dir):
    write(deck_dir, "common/base.toml", 'include = ["deeper/physics.toml"]\n[contact]\nk_n = 1.0\nk_t = 2.0\n'
                                        '[vdw]\nA = 3e-20\n')
    write(deck_dir, "common/deeper/physics.toml", '[contact]\nk_n = 0.5\nk_r = 7.0\n[aggregate]\n'
                                                  'path = "../../agg.vtk"\n')
    write(deck_dir, "common/later.toml", "[contact]\nk_t = 3.0\ngamma_n = 1e-9\n")
    top = write(deck_dir, "d.toml", 'include = ["common/base.toml", "common/later.toml"]\n' +
                BASE.replace('[aggregate]\npath = "agg.vtk"\n', "") + "[contact]\ngamma_n = 2e-9\n")
    deck = load_deck(top)
    assert deck.get("contact", "k_n") == 1.0            # base.toml beats the file it includes
    assert deck.get("contact", "k_r") == 7.0            # nested include
    assert deck.get("contact", "k_t") == 3.0            # later include beats earlier
    assert deck.get("contact", "gamma_n") == 2e-9       # own value beats every include
    assert deck.get("vdw", "A") == 3e-20
    assert deck.get("aggregate", "path") == str(deck_dir / "agg.vtk")   # relative to physics.toml
    assert deck.source("contact", "k_r") == str(deck_dir / "common/deeper/physics.toml")
    assert "include" not in deck.to_dict()
    assert len(deck.files) == 4


def test_include_cycle_names_the_chain(deck_dir):
    write(deck_dir, "a.toml", 'include = ["b.toml"]\n')
    write(deck_dir, "b.toml", 'include = ["a.toml"]\n')
    top = write(deck_dir, "d.toml", 'include = ["a.toml"]\n' + BASE)
    err = error_of(top)
    assert "include cycle" in err.detail and "d.toml -> a.toml -> b.toml -> a.toml" in err.detail
    assert err.key == "include" and err.file == str(deck_dir / "b.toml")


def test_include_missing_or_bad(deck_dir):
    err = error_of(write(deck_dir, "d.toml", 'include = ["nope.toml"]\n' + BASE))
    assert err.key == "include" and "nope.toml" in err.detail and err.line == 1
    err = error_of(write(deck_dir, "e.toml", "include = 3\n" + BASE))
    assert err.key == "include"


# --- overrides ------------------------------------------------------------------------------------------

def test_overrides_are_toml_values_with_string_fallback(deck_dir, monkeypatch):
    path = write(deck_dir, "d.toml", BASE)
    sub = deck_dir / "elsewhere"
    sub.mkdir()
    write(sub, "other.vtk", "")
    monkeypatch.chdir(sub)
    deck = load_deck(path, ["contact.k_n=2e4", "output.vtu=false", "aggregate.path=other.vtk",
                            "aggregate.type=vtk", "run.n_dumps=5", "neck.frac_necks = 0.25"])
    assert deck.get("contact", "k_n") == 2e4 and deck.source("contact", "k_n") == "--set"
    assert deck.get("output", "vtu") is False
    assert deck.get("aggregate", "path") == str(sub / "other.vtk")
    assert deck.get("run", "n_dumps") == 5 and deck.get("neck", "frac_necks") == 0.25
    deck = load_deck(path, ["mode=restructuring"])
    assert deck.variant == "restructuring"


def test_override_errors(deck_dir):
    path = write(deck_dir, "d.toml", BASE)
    err = error_of(path, ["contact.k_n"])
    assert "TABLE.KEY=VALUE" in err.detail
    err = error_of(path, ["dt=1e-14"])
    assert "run.dt" in err.fix
    err = error_of(path, ["contact.k_nn=3"])
    assert err.key == "contact.k_nn" and err.file == "--set"
    err = error_of(path, ["run.n_dumps=5.5"])
    assert err.key == "run.n_dumps"
    assert parse_override("aggregate.type=vtk") == ("aggregate", "type", "vtk")
    assert parse_override("tip.n_force_pts=100") == ("tip", "n_force_pts", 100)


# --- run-table relations ---------------------------------------------------------------------------------

def test_multiple_time_stepping_refuses_predicted_dashpots(deck_dir):
    path = write(deck_dir, "d.toml", BASE)
    err = error_of(path, ["run.soft_interval=5", 'run.dashpot="predicted"'])
    assert err.key == "run.soft_interval" and "lagged" in err.fix
    assert load_deck(path, ["run.soft_interval=5"]).get("run", "soft_interval") == 5
    assert load_deck(path, ['run.dashpot="predicted"']).get("run", "soft_interval") == 1


def test_dump_period_converts_to_n_dumps(deck_dir):
    text = BASE.replace("n_dumps = 10", "dump_period = 1000")
    deck = load_deck(write(deck_dir, "d.toml", text))
    assert deck.get("run", "n_dumps") == 10 and "dump_period" not in deck.tables["run"]
    err = error_of(write(deck_dir, "e.toml", BASE.replace("n_dumps = 10", "n_dumps = 10\ndump_period = 5")))
    assert err.key == "run.dump_period"
    again = write(deck_dir, "resolved.toml", deck.to_toml())
    assert load_deck(again).get("run", "n_dumps") == 10


def test_too_many_dumps_or_too_short(deck_dir):
    err = error_of(write(deck_dir, "d.toml", BASE.replace("n_dumps = 10", "n_dumps = 20000")))
    assert err.key == "run.n_dumps" and "10000" in err.detail
    err = error_of(write(deck_dir, "e.toml", BASE.replace("t_tot = 5e-10", "t_tot = 1e-14")))
    assert err.key == "run.t_tot"


def test_other_relations(deck_dir):
    err = error_of(write(deck_dir, "a.toml", BASE.replace("f_coat_max = 1e-11\n", "")))
    assert err.key == "coating.f_coat_max"
    err = error_of(write(deck_dir, "b.toml", BASE + 'model = "sphere"\n'))
    assert err.key == "coating.drag_coefficient"
    text = BASE.replace('"restructure"', '"deform"').replace("[coating]", "[deform]\napplied_particle_i = 3\n"
                                                                          "[coating]")
    err = error_of(write(deck_dir, "c.toml", text))
    assert err.key == "deform.applied_particle_j"
    gen = 'mode = "generate"\n[run]\ndt = 5e-13\nt_tot = 5e-9\n[generate]\nn_part = 50\n'
    err = error_of(write(deck_dir, "g.toml", gen))
    assert err.key == "generate.box_size"
    deck = load_deck(write(deck_dir, "h.toml", gen + "box_size = 3e-7\n"))
    assert not deck.has("aggregate") and not deck.has("neck") and not deck.has("contact")
    assert load_deck(write(deck_dir, "h2.toml", gen + "box_size = 3e-7\n[contact]\n")).has("contact")
    deck = load_deck(write(deck_dir, "i.toml", gen.replace("n_part = 50", 'n_part = 50\nmethod = "tunable"')))
    assert deck.get("generate", "df") == 1.78


def test_to_toml_round_trip(deck_dir, tmp_path_factory):
    deck = load_deck(write(deck_dir, "d.toml", BASE + "[contact]\n[substrate]\nsize = 9e-7\n"))
    text = deck.to_toml()
    parsed = tomllib.loads(text)
    assert parsed["mode"] == "restructure" and "include" not in parsed
    assert parsed["contact"]["k_n"] == 1e4
    assert "vdw" not in parsed and "neck" not in parsed     # absent effects stay absent when reloaded
    elsewhere = tmp_path_factory.mktemp("other")
    again = load_deck(write(elsewhere, "deck.toml", text))
    assert again.to_dict() == deck.to_dict()


# --- derived numbers ------------------------------------------------------------------------------------

def test_stability_report_numbers(deck_dir):
    deck = load_deck(write(deck_dir, "d.toml", BASE + "[contact]\n[neck]\n"))
    rep = stability_report(deck)
    m = 4 / 3 * math.pi * (14e-9) ** 3 * 1700
    assert rep["mass"] == pytest.approx(m) == particle_mass(14e-9, 1700.0)
    assert rep["inertia"] == pytest.approx(0.4 * m * (14e-9) ** 2)
    assert rep["n_steps"] == 10000 and rep["dump_period"] == 1000
    springs = {s["key"]: s for s in rep["springs"]}
    assert rep["spring_tables"] == ["contact", "neck"]
    assert {s["key"].split(".")[0] for s in rep["springs"]} == {"contact", "neck"}
    assert springs["contact.k_n"]["omega"] == pytest.approx(math.sqrt(2e4 / m))
    assert springs["neck.k_t_bond"]["omega"] == pytest.approx(math.sqrt(7e5 / m))
    assert springs["neck.k_r_bond"]["omega"] == pytest.approx(math.sqrt(5e5 / m))
    assert rep["stiffest"] == "neck.k_t_bond"
    assert rep["dt_crit_min"] == pytest.approx(2 / math.sqrt(7e5 / m))
    dampers = {d["key"]: d for d in rep["dampers"]}
    gn = dampers["contact.gamma_n"]
    assert gn["nu"] == pytest.approx(5e-9 / (m / 2))
    zeta = 5e-9 / (2 * math.sqrt(1e4 * m / 2))
    assert gn["zeta"] == pytest.approx(zeta)
    assert gn["restitution"] == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)))
    assert dampers["neck.gamma_n_bond"]["zeta"] > 1 and dampers["neck.gamma_n_bond"]["restitution"] == 0.0


def test_wall_springs_and_dt_warnings(deck_dir, aggregates):
    from sootdem_cli.modes import run_scene
    from sootdem_cli.scene.checks import check_time_step, time_step_limits

    deck = load_deck(write(deck_dir, "d.toml", BASE + "[contact]\n[neck]\n[substrate]\n"), ["run.dt=5e-13"])
    rep = stability_report(deck)
    springs = {s["key"]: s for s in rep["springs"]}
    assert springs["substrate.k_n"]["omega"] == pytest.approx(math.sqrt(1e4 / rep["mass"]))
    assert springs["substrate.k_t"]["omega"] == pytest.approx(math.sqrt(3.5e4 / rep["mass"]))
    # The verdict is the scene check on the run's own scene (the one `sootdem run` and `sootdem check` judge):
    # here two touching primaries, necked, resting on the substrate. 5e-13 s is beyond their limit, whatever the
    # policy but "off".
    pair = aggregates.write("pair", aggregates.chain(2) + [0.0, 0.0, aggregates.r])
    base = [f"aggregate.path={pair!r}", 'aggregate.type="h5"']

    def verdict(*overrides):
        d = load_deck(deck.path, base + list(overrides))
        return check_time_step(run_scene(d), d.get("run", "dt_check", "warn"), file=d.path)

    with pytest.raises(DeckError) as info:
        verdict("run.dt=5e-13")
    assert info.value.key == "run.dt" and "beyond the stability limit" in str(info.value)
    limit = time_step_limits(run_scene(load_deck(deck.path, base))).dt_stable
    assert 5e-14 < limit < 1.5e-13
    warnings = verdict(f"run.dt={0.99 * limit}")
    assert len(warnings) == 1 and "accurate dt <=" in warnings[0]
    assert verdict("run.dt=5e-14") == []
    assert verdict("run.dt=5e-13", 'run.dt_check="off"') == []
    with pytest.raises(DeckError) as info:
        verdict(f"run.dt={0.99 * limit}", "run.dt_check=error")
    assert info.value.key == "run.dt"


def test_report_has_only_the_springs_present(deck_dir):
    # No spring table: no spring limit on dt, no warning even for a large step.
    deck = load_deck(write(deck_dir, "d.toml", BASE), ["run.dt=5e-13"])
    rep = stability_report(deck)
    assert rep["springs"] == [] and rep["dampers"] == [] and rep["spring_tables"] == []
    assert rep["stiffest"] is None and rep["safe_dt"] == math.inf
    assert "springs: none" in format_report(rep)
    # Only [contact]: the neck springs that used to be implied are gone from the report and the warnings.
    deck = load_deck(write(deck_dir, "e.toml", BASE + "[contact]\n"), ["run.dt=5e-13"])
    rep = stability_report(deck)
    assert {s["key"] for s in rep["springs"]} == {f"contact.k_{m}" for m in "ntro"}
    assert rep["stiffest"] == "contact.k_t" and "springs: none" not in format_report(rep)
    # Only [tip] (a wall) in an AFM deck.
    text = BASE.replace('"restructure"', '"afm"').split("[coating]")[0] + "[tip]\n"
    rep = stability_report(load_deck(write(deck_dir, "f.toml", text)))
    assert rep["spring_tables"] == ["tip"] and rep["stiffest"] == "tip.k_t"


def test_one_step_count_everywhere(deck_dir):
    """One formula, deck.derived.step_count: 5e-8 s of 5e-14 s steps is 1,000,000 steps (the quotient is
    999999.9999999999), and the deck, `sootdem check` and the study's dump count all say so."""
    from sootdem_cli.deck.derived import n_steps, step_count
    from sootdem_cli.ensemble.study import _n_dumps_override

    assert 5e-8 / 5e-14 < 1_000_000 and step_count(5e-8, 5e-14) == 1_000_000
    assert step_count(1e-11, 5e-14) == 200 and step_count(1.5e-13, 1e-13) == 1
    deck = load_deck(write(deck_dir, "d.toml", BASE), ["run.t_tot=5e-8", "run.n_dumps=1000000"])
    assert n_steps(deck) == deck.n_steps == stability_report(deck)["n_steps"] == 1_000_000
    assert _n_dumps_override(2_000_000, 5e-8, 5e-14) == ["run.n_dumps=1000000"]
    with pytest.raises(DeckError):
        load_deck(write(deck_dir, "d.toml", BASE), ["run.t_tot=5e-8", "run.n_dumps=1000001"])
