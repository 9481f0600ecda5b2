"""The published XML deck format: lets, includes, mapping onto tables, conversion to TOML."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import pytest

from sootdem_cli.deck.load import load_deck
from sootdem_cli.deck.convert import convert_xml
from sootdem_cli.deck.xml import XML_IDS, read_xml
from sootdem_cli.errors import DeckError

REFERENCE = Path(__file__).parent / "data" / "reference_decks"


def let(name, kind, value):
    return f'    <let id="{name}" type="{kind}">{value}</let>\n'


def sim(kind, body):
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<simulation type="{kind}">\n{body}</simulation>\n'


def inc(body):
    return f"<include_file>\n{body}</include_file>\n"


GENERAL = (let("dt", "real", "5e-14") + let("t_tot", "real", "5e-10") + let("n_dumps", "integer", "10")
           + let("r_verlet", "real", "42e-9") + let("neighbor_update_period", "integer", "20")
           + let("rho", "real", "1700.0") + let("r_part", "real", "14e-9"))
AGG = let("aggregate_type", "string", "vtk") + let("aggregate_path", "path", "agg.vtk")


def write(folder, name, text):
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def xml_error(path) -> DeckError:
    with pytest.raises(DeckError) as info:
        read_xml(path)
    return info.value


def test_nested_includes_map_ids_and_resolve_paths(tmp_path):
    write(tmp_path, "params/physics.xml", inc(let("k_n", "real", "20000.0") + let("A", "real", "1e-19")
                                              + "    <include>deeper/bond.xml</include>\n"))
    # The aggregate path is declared in the nested include, so it resolves against that include's folder.
    write(tmp_path, "params/deeper/bond.xml", inc(let("k_n_bond", "real", "1e5") + let("d_crit", "real", "1e-9")
                                                  + let("aggregate_path", "path", "../../agg.vtk")))
    write(tmp_path, "agg.vtk", "")
    # An include placed before the lets still comes after them, as in the reference loader.
    body = ("    <include>params/physics.xml</include>\n" + GENERAL
            + let("aggregate_type", "string", "vtk") + let("frac_necks", "real", "0.8")
            + let("rng_seed", "integer", "3") + let("k_n_substrate", "real", "1e4")
            + let("substrate_size", "real", "9e-7") + let("A_substrate", "real", "1e-19"))
    top = write(tmp_path, "deck.xml", sim("afm_necking_fraction", body))
    deck = read_xml(top)
    raw = deck.raw
    assert raw["mode"] == "afm" and raw["variant"] == "afm_necking_fraction"
    # neighbor_update_period only costs time with a skin-tested list: replaced, with a note
    assert raw["run"] == {"dt": 5e-14, "t_tot": 5e-10, "n_dumps": 10, "r_verlet": 42e-9, "rng_seed": 3}
    assert any("neighbor_update_period = 20 replaced by the skin-tested" in n for n in deck.notes)
    assert raw["material"] == {"rho": 1700.0, "r_part": 14e-9}
    assert raw["contact"] == {"k_n": 20000.0}
    assert raw["neck"] == {"k_n_bond": 1e5, "d_crit": 1e-9, "frac_necks": 0.8, "energy_convention": "reference"}
    assert raw["vdw"] == {"A": 1e-19}
    assert raw["substrate"] == {"k_n": 1e4, "size": 9e-7, "A": 1e-19}
    assert raw["aggregate"]["path"] == str(tmp_path / "agg.vtk")
    assert "tip" not in raw and "coating" not in raw
    assert deck.origins[("neck", "k_n_bond")] == (str(tmp_path / "params/deeper/bond.xml"), 2)
    assert len(deck.files) == 3
    loaded = load_deck(top)
    # Exactly the effect tables the XML deck has keys for: no tip key, so no tip in the scene.
    assert loaded.mode == "afm" and loaded.effects == ["contact", "neck", "vdw", "substrate"]
    assert not loaded.has("tip") and loaded.get("tip", "A") is None
    assert loaded.get("contact", "k_t") == 1e4 and loaded.source("contact", "k_t") == "default"
    assert loaded.source("contact", "k_n") == str(tmp_path / "params/physics.xml")
    assert loaded.get("neck", "energy_convention") == "reference"
    assert loaded.get("run", "r_verlet") == 42e-9 and loaded.get("vdw", "cutoff") == 42e-9


def test_duplicates_and_types(tmp_path):
    write(tmp_path, "common.xml", inc(let("dt", "real", "1e-14")))
    err = xml_error(write(tmp_path, "a.xml", sim("restructuring", GENERAL + "<include>common.xml</include>\n")))
    assert "multiple definition of real parameter `dt`" in err.detail
    assert err.file == str(tmp_path / "common.xml") and err.line == 2
    # One id may exist once per type; the value of the type the driver reads is kept.
    deck = read_xml(write(tmp_path, "b.xml", sim("restructuring", GENERAL + let("n_dumps", "real", "3.0"))))
    assert deck.raw["run"]["n_dumps"] == 10 and any("n_dumps" in n for n in deck.notes)
    # GUI configs have one namespace for all types.
    err = xml_error(write(tmp_path, "c.xml", sim("gui_restructuring", GENERAL + let("n_dumps", "real", "3.0"))))
    assert "multiple definition" in err.detail


@pytest.mark.parametrize("body, words", [
    (let("dt", "float", "1e-14"), "unrecognized parameter type"),
    (let("dt", "real", ""), "has no value"),
    (let("dt", "real", "fast"), "not a real number"),
    (let("n_dumps", "integer", "1e4"), "not an integer"),
    ('<let type="real">1</let>\n', "`id` attribute"),
    ('<let id="dt">1</let>\n', "`type` attribute"),
    (let("d_krit", "real", "1e-9"), "unknown parameter"),
    (let("filling_angle", "real", "10"), "filling-angle"),
])
def test_let_errors_name_file_and_line(tmp_path, body, words):
    err = xml_error(write(tmp_path, "d.xml", sim("restructuring", "\n" + body)))
    assert words in str(err)
    assert err.file == str(tmp_path / "d.xml") and err.line == 4


def test_structure_errors(tmp_path):
    err = xml_error(write(tmp_path, "a.xml", "<simulation type='restructuring'>\n<let id='dt' type='real'>1"
                                              "</lett>\n</simulation>\n"))
    assert "malformed XML" in err.detail and err.line == 2
    err = xml_error(write(tmp_path, "b.xml", "<deck type='restructuring'/>\n"))
    assert "`simulation`" in err.detail
    err = xml_error(write(tmp_path, "c.xml", "<simulation/>\n"))
    assert "`type` attribute" in err.detail
    err = xml_error(write(tmp_path, "d.xml", sim("restructurin", GENERAL)))
    assert err.key == "mode" and "restructuring" in err.fix
    write(tmp_path, "wrong_root.xml", sim("restructuring", ""))
    err = xml_error(write(tmp_path, "e.xml", sim("restructuring", "<include>wrong_root.xml</include>\n")))
    assert "`include_file`" in err.detail and err.file == str(tmp_path / "wrong_root.xml")
    err = xml_error(write(tmp_path, "f.xml", sim("restructuring", "<include>missing.xml</include>\n")))
    assert "missing.xml" in err.detail and err.line == 3
    err = xml_error(write(tmp_path, "g.xml", sim("restructuring", let("d_krit", "real", "1"))))
    assert "d_crit" in err.fix


def test_include_cycle(tmp_path):
    write(tmp_path, "one.xml", inc("<include>two.xml</include>\n"))
    write(tmp_path, "two.xml", inc("<include>one.xml</include>\n"))
    err = xml_error(write(tmp_path, "top.xml", sim("restructuring", "<include>one.xml</include>\n")))
    assert "include cycle: top.xml -> one.xml -> two.xml -> one.xml" in err.detail
    assert err.file == str(tmp_path / "two.xml") and err.line == 2
    err = xml_error(write(tmp_path, "self.xml", inc("<include>self.xml</include>\n").replace(
        "include_file>", "simulation>").replace("<simulation>", "<simulation type='restructuring'>", 1)))
    assert "include cycle" in err.detail


def test_special_ids(tmp_path):
    body = GENERAL + AGG + let("n_overlap_iter", "integer", "10000") + let("e_crit", "real", "1e-18")
    deck = read_xml(write(tmp_path, "a.xml", sim("restructuring", body)))
    assert deck.raw["neck"]["remove_gaps"] is True
    assert "e_crit" not in str(deck.raw)
    assert any("e_crit" in n for n in deck.notes) and any("n_overlap_iter" in n for n in deck.notes)
    deck = read_xml(write(tmp_path, "b.xml", sim("restructuring", body.replace(">10000<", ">0<"))))
    assert deck.raw["neck"]["remove_gaps"] is False


def test_aggregation_maps_to_generate(tmp_path):
    body = (GENERAL + let("n_part", "integer", "50") + let("box_size", "real", "3e-7")
            + let("v0_part", "real", "1.0") + let("d_crit", "real", "1e-9") + let("k_n_bond", "real", "1e5"))
    path = write(tmp_path, "agg.xml", sim("aggregation", body))
    deck = read_xml(path)
    assert deck.raw["generate"] == {"n_part": 50, "box_size": 3e-7, "v0_part": 1.0, "d_crit": 1e-9}
    assert "neck" not in deck.raw and any("k_n_bond" in n for n in deck.notes)
    loaded = load_deck(path)
    assert loaded.mode == "generate" and not loaded.has("neck") and not loaded.has("aggregate")
    assert loaded.effects == []     # the deck sets no contact, vdw or neck key


def test_strength_and_coating_models(tmp_path):
    write(tmp_path, "agg.vtk", "")
    write(tmp_path, "necks.vtk", "")
    ns = (let("mean_neck_radius", "real", "5e-9") + let("std_neck_radius", "real", "1e-9")
          + let("neck_strength_constant", "real", "0.1"))
    coat = let("f_coat_max", "real", "1e-11") + let("f_coat_cutoff", "real", "5.6e-8") + let(
        "f_coat_drop_rate", "real", "178571429")
    base = GENERAL + AGG + let("rng_seed", "integer", "0") + let("e_crit", "real", "1")

    deck = load_deck(write(tmp_path, "a.xml", sim("restructuring_breaking_necks", base + coat + ns)))
    assert deck.get("neck", "strengths") == "radius" and deck.get("coating", "model") == "pair"

    deck = load_deck(write(tmp_path, "b.xml", sim("restructuring_breaking_necks", base + coat
                                                  + let("necks_path", "path", "necks.vtk"))))
    assert deck.get("neck", "strengths") == "file" and deck.get("neck", "necks_path") == str(tmp_path / "necks.vtk")

    err = xml_error(write(tmp_path, "c.xml", sim("restructuring_breaking_necks", base + coat + ns
                                                 + let("necks_path", "path", "necks.vtk"))))
    assert "mutually exclusive" in err.detail
    err = xml_error(write(tmp_path, "c2.xml", sim("restructuring_breaking_necks", base + coat)))
    assert "either `necks_path`" in err.detail

    sphere = base + ns + let("f_coat_max", "real", "1e-11") + let("drag_coefficient", "real", "1e-9")
    deck = load_deck(write(tmp_path, "d.xml", sim("restructuring_breaking_necks_sphere_force", sphere)))
    assert deck.get("coating", "model") == "sphere" and deck.variant == "restructuring_breaking_necks_sphere_force"

    anchored = sphere + coat.replace(let("f_coat_max", "real", "1e-11"), "") + let("substrate_size", "real", "9e-7")
    deck = load_deck(write(tmp_path, "e.xml", sim("restructuring_breaking_necks_sphere_force", anchored)))
    assert deck.get("coating", "model") == "hemisphere" and deck.has("substrate")
    assert deck.variant == "anchored_restructuring_breaking_necks_sphere_force"
    assert deck.get("coating", "wet_substrate") is True

    gui = (GENERAL.replace(let("t_tot", "real", "5e-10"), "").replace(let("n_dumps", "integer", "10"), "")
           + let("dump_period", "integer", "1000") + AGG + coat + let("e_mean", "real", "5e-19")
           + let("e_stdev", "real", "4e-19") + let("d_crit", "real", "1e-9"))
    path = write(tmp_path, "gui.xml", sim("gui_restructuring_breaking", gui))
    with pytest.raises(DeckError) as info:
        load_deck(path)
    assert info.value.key == "run.t_tot" and "--set run.t_tot" in info.value.fix
    deck = load_deck(path, ["run.t_tot=1e-10"])
    assert deck.get("neck", "strengths") == "energy"
    assert deck.get("run", "n_dumps") == 2 and deck.variant == "gui_restructuring_breaking"


def test_convert_writes_relative_paths_and_validates(tmp_path):
    write(tmp_path, "data/agg.vtk", "")
    src = write(tmp_path, "decks/deck.xml", sim("restructuring", GENERAL + let("aggregate_path", "path",
                                                                                "../data/agg.vtk")
                                               + let("f_coat_max", "real", "1e-11")
                                               + let("f_coat_cutoff", "real", "5.6e-8")))
    out = tmp_path / "converted" / "deck.toml"
    out.parent.mkdir()
    text = convert_xml(src, out)
    parsed = tomllib.loads(text)
    assert parsed["mode"] == "restructure" and parsed["variant"] == "restructuring"
    assert parsed["aggregate"]["path"] == "../data/agg.vtk"
    assert parsed["coating"]["model"] == "pair"
    assert "neck" not in parsed and "contact" not in parsed and "vdw" not in parsed
    out.write_text(text)
    assert load_deck(out).to_dict() == load_deck(src).to_dict()
    beside = tomllib.loads(convert_xml(src))
    assert beside["aggregate"]["path"] == "../data/agg.vtk"
    with_set = tomllib.loads(convert_xml(src, out, ["run.n_dumps=5"]))
    assert with_set["run"]["n_dumps"] == 5


def test_every_reference_id_maps_into_the_schema():
    from sootdem_cli.deck.schema import TABLES

    for name, (table, key) in XML_IDS.items():
        assert key in TABLES[table].params, name


@pytest.mark.parametrize("name, mode, checks", [
    ("deposition_input.xml", "deposit", {("substrate", "size"): 7e-7, ("deposit", "vz0"): 1.0,
                                          ("neck", "remove_gaps"): True, ("run", "n_dumps"): 500}),
    ("afm_necking_fraction_input.xml", "afm", {("tip", "A"): 1e-18, ("neck", "frac_necks"): 0.98,
                                                ("tip", "n_force_pts"): 10000, ("substrate", "A"): 1e-19}),
    ("restructuring_input.xml", "restructure", {("coating", "f_coat_drop_rate"): 178571429.0,
                                                 ("neck", "frac_necks"): 0.8, ("run", "r_verlet"): 70e-9,
                                                 ("contact", "mu_r"): 0.1, ("neck", "k_n_bond"): 1e5}),
])
def test_published_decks_convert_and_validate(tmp_path, name, mode, checks):
    for f in REFERENCE.glob("*.xml"):
        shutil.copy(f, tmp_path / f.name)
    deck = load_deck(tmp_path / name, check_files=False)
    assert deck.mode == mode and deck.variant == name.replace("_input.xml", "")
    for (table, key), value in checks.items():
        assert deck.get(table, key) == value, (table, key)
    assert deck.source("contact", "k_n") == str(tmp_path / "common_include.xml")
    assert deck.get("neck", "energy_convention") == "reference"
    assert deck.source("neck", "energy_convention") == str(tmp_path / name)   # set by the converter
    out = tmp_path / "converted.toml"
    text = convert_xml(tmp_path / name, out)
    assert tomllib.loads(text)["neck"]["energy_convention"] == "reference"
    # The published neighbor_update_period = 20 becomes the skin test, said in a comment
    assert "neighbor_update_period" not in tomllib.loads(text)["run"] and deck.get("run", "neighbor_update_period") is None
    assert "# note: neighbor_update_period = 20 replaced by the skin-tested neighbour list" in text
    out.write_text(text)
    converted = load_deck(out, check_files=False)
    assert converted.to_dict() == deck.to_dict()
    assert converted.get("neck", "energy_convention") == "reference"
    # With a placeholder aggregate the file check passes too.
    agg = Path(deck.get("aggregate", "path"))
    agg.parent.mkdir(parents=True, exist_ok=True)
    agg.write_text("")
    assert load_deck(tmp_path / name).mode == mode


def test_a_toml_deck_keeps_its_neighbor_update_period(tmp_path):
    """Only an XML deck's period is replaced: a TOML deck that asks for a fixed period gets it."""
    for f in REFERENCE.glob("*.xml"):
        shutil.copy(f, tmp_path / f.name)
    out = tmp_path / "converted.toml"
    out.write_text(convert_xml(tmp_path / "restructuring_input.xml", out))
    deck = load_deck(out, ["run.neighbor_update_period=20"], check_files=False)
    assert deck.get("run", "neighbor_update_period") == 20


def test_a_period_of_zero_asks_for_the_skin_test(tmp_path):
    """`--set run.neighbor_update_period=0` undoes a TOML deck's fixed period (what `sootdem study` prints when it
    suggests the skin-tested list); a negative period is refused with the key named."""
    import numpy as np

    from sootdem_cli.engine import params as p
    from sootdem_cli.scene.build import make_scene

    for f in REFERENCE.glob("*.xml"):
        shutil.copy(f, tmp_path / f.name)
    out = tmp_path / "converted.toml"
    out.write_text(convert_xml(tmp_path / "restructuring_input.xml", out))
    periods = {}
    for value in (20, 0):
        deck = load_deck(out, [f"run.neighbor_update_period={value}"], check_files=False)
        scene = make_scene(deck.tables, np.array([[0.0, 0.0, 0.0], [3e-8, 0.0, 0.0]]), np.full(2, 1.4e-8))
        periods[value] = int(scene.IP[p.REBUILD_PERIOD])
    assert periods == {20: 20, 0: 0}
    with pytest.raises(DeckError) as err:
        load_deck(out, ["run.neighbor_update_period=-1"], check_files=False)
    assert "neighbor_update_period" in str(err.value)
