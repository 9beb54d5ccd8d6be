"""Campaign specifications: parameters, grid × sample × seeds, TOML and command line, errors.
No cluster here (tests/services/test_campaign.py runs campaigns)."""

import itertools

import pytest

from mpc_track.models.errors import MpcTrackError
from mpc_track.services.campaign import CampaignError, CampaignSpec, main
from mpc_track.services.campaign.cli import parse_args as parse
from mpc_track.services.campaign.cli import spec_from_args
from mpc_track.services.campaign.run import build, flatten
from mpc_track.services.campaign.spec import RunSpec, load_toml, merge_command_line, spec_from_dict


def test_campaign_error_is_a_project_input_error():
    assert issubclass(CampaignError, MpcTrackError) and issubclass(CampaignError, ValueError)


@pytest.mark.parametrize("fixed, words", [
    ({"radius": 50}, ["'radius'", "radius_m", "alpha_K"]),          # unknown key: the known ones listed
    ({"radius_m": -5}, ["radius_m", "> 0"]),
    ({"radius_m": "wide"}, ["radius_m", "'wide'", "float"]),
    ({"solver": "gauss-seidel"}, ["solver", "ipopt", "sqp", "lm", "newton"]),
    ({"n": 2}, ["n", "3..12"]),
    ({"seed": 1.5}, ["seed", "integer"]),
    ({"alpha_0": True}, ["alpha_0"]),
    ({"target": "shark"}, ["target", "fish", "stationary"]),
    ({"multipath_probability": 1.5}, ["multipath_probability", "0..1"]),
])
def test_a_bad_value_names_its_key_and_what_is_allowed(fixed, words):
    with pytest.raises(CampaignError) as info:
        CampaignSpec("paper-r50", fixed=fixed)
    for word in words:
        assert word in str(info.value)


def test_grid_times_seeds_gives_every_combination_once():
    spec = CampaignSpec("paper-r50", fixed={"duration_s": 80},
                        grid={"radius_m": [25, 50, 100], "solver": ["ipopt", "sqp"]},
                        seeds=4)
    runs = spec.runs()
    combos = {(r.values["radius_m"], r.values["solver"], r.values["seed"]) for r in runs}
    expected = {(r, s, k) for r in (25.0, 50.0, 100.0) for s in ("ipopt", "sqp") for k in range(4)}
    assert len(runs) == 24 and combos == expected
    assert all(r.values["duration_s"] == 80.0 for r in runs)
    assert len({r.run_id for r in runs}) == 24


def test_vary_seed_starts_at_the_fixed_seed():
    runs = CampaignSpec("paper-r50", fixed={"seed": 100}, seeds=3).runs()
    assert [r.values["seed"] for r in runs] == [100, 101, 102]


def test_run_id_depends_on_content_not_on_order_or_campaign():
    a = CampaignSpec("paper-r50", grid={"radius_m": [25, 50], "solver": ["sqp"]}, seeds=2).runs()
    b = CampaignSpec("paper-r50", grid={"solver": ["sqp"], "radius_m": [50, 25]}, seeds=5).runs()
    assert {r.run_id for r in a} < {r.run_id for r in b}  # the larger campaign contains the smaller
    assert RunSpec("paper-r50", (("seed", 1),)).run_id != RunSpec("paper-r25", (("seed", 1),)).run_id


def test_random_sample_is_repeatable_and_inside_its_ranges():
    def sample(seed):
        return CampaignSpec("paper-r50", points=50, uniform={"alpha_0": [0.0, 1.0], "n": [3, 5]},
                            choice={"solver": ["ipopt", "sqp"]}, sample_seed=seed).runs()

    runs = sample(7)
    assert [r.params for r in runs] == [r.params for r in sample(7)]
    assert [r.params for r in runs] != [r.params for r in sample(8)]
    values = [r.values for r in runs]
    assert all(0.0 <= v["alpha_0"] <= 1.0 for v in values)
    assert {v["n"] for v in values} == {3, 4, 5} and all(isinstance(v["n"], int) for v in values)
    assert {v["solver"] for v in values} == {"ipopt", "sqp"}


def test_toml_file_and_command_line_describe_the_same_campaign(tmp_path):
    path = tmp_path / "campaign.toml"
    path.write_text('scenario = "paper-r50"\nvary = ["seed"]\nruns = 3\n[set]\nduration_s = 60\n'
                    '[grid]\nradius_m = [25, 50]\n[sample]\npoints = 2\nuniform = { alpha_0 = [0.0, 1.0] }\n')
    from_file = spec_from_dict(load_toml(path))
    from_options = spec_from_args(parse(["--scenario", "paper-r50", "--vary", "seed", "--runs", "3",
                                         "--set", "duration_s=60", "--grid", "radius_m=25,50",
                                         "--sample", "2", "--uniform", "alpha_0=0:1"]))
    assert [r.run_id for r in from_file.runs()] == [r.run_id for r in from_options.runs()]
    assert len(from_file.runs()) == 2 * 2 * 3
    # the command line wins key by key over the file
    mixed = spec_from_args(parse(["--config", str(path), "--grid", "radius_m=100", "--runs", "1"]))
    assert {r.values["radius_m"] for r in mixed.runs()} == {100.0} and len(mixed.runs()) == 2


@pytest.mark.parametrize("data, words", [
    ({"scenario": "paper-r50", "grids": {}}, ["grids", "allowed"]),
    ({"scenario": "paper-r50", "vary": ["radius_m"], "runs": 3}, ["vary", "seed", "--grid"]),
    ({"scenario": "paper-r50", "vary": ["seed"]}, ["--runs"]),
    ({"scenario": "paper-r50", "runs": 3}, ["--vary seed"]),
    ({"scenario": "paper-r50", "grid": {"solver": ["sqp"]}, "set": {"solver": "ipopt"}}, ["solver", "twice"]),
    ({"scenario": "paper-r50", "grid": {"radius_m": [25, 25]}}, ["radius_m", "repeated"]),
    ({"scenario": "paper-r50", "sample": {"points": 3}}, ["--uniform"]),
    ({"scenario": "paper-r50", "sample": {"uniform": {"alpha": [0, 1]}}}, ["--sample"]),
    ({"scenario": "paper-r50", "sample": {"points": 3, "uniform": {"alpha": [1, 0]}}}, ["alpha", "lo must be <= hi"]),
    ({"scenario": "paper-r50", "sample": {"points": 3, "uniform": {"solver": ["a", "b"]}}}, ["solver", "choice"]),
    ({"scenario": ""}, ["scenario"]),
])
def test_malformed_campaigns_are_refused_with_the_reason(data, words):
    with pytest.raises(CampaignError) as info:
        spec_from_dict(data)
    for word in words:
        assert word in str(info.value)


def test_bad_toml_and_bad_assignments_are_campaign_errors(tmp_path):
    (tmp_path / "bad.toml").write_text("scenario = \n")
    with pytest.raises(CampaignError, match="not valid TOML"):
        load_toml(tmp_path / "bad.toml")
    with pytest.raises(CampaignError, match="no such campaign file"):
        load_toml(tmp_path / "missing.toml")
    with pytest.raises(CampaignError, match="KEY=VALUE"):
        merge_command_line({}, sets=["radius_m"])
    with pytest.raises(CampaignError, match="LO:HI"):
        merge_command_line({}, uniforms=["alpha=0.5"])


def test_build_applies_every_parameter_to_the_simulator():
    values = {"seed": 3, "n": 4, "radius_m": 40.0, "alpha": 0.2, "alpha_3": 1.0, "solver": "sqp",
              "estimator": "truth", "estimator_sigma_m": 3.0, "gps_sigma_m": 0.5, "toa_sigma_s": 2e-3,
              "multipath_probability": 0.1, "duration_s": 100.0, "target": "stationary"}
    scenario, config = build(RunSpec("paper-r50", tuple(sorted(values.items()))))
    assert (scenario.n, scenario.radius_m, scenario.duration_s) == (4, 40.0, 100.0)
    assert scenario.alpha == (0.2, 0.2, 0.2, 1.0)
    assert (config.seed, config.solver, config.estimator, config.estimator_sigma_m, config.gps_sigma_m) == \
        (3, "sqp", "truth", 3.0, 0.5)
    assert (config.channel.toa_sigma_s, config.channel.multipath_probability) == (2e-3, 0.1)
    import numpy as np

    assert scenario.start(np.random.default_rng(0), 40.0).shape == (4, 2)
    np.testing.assert_array_equal(scenario.target(3, 100.0).position(50.0), [0.0, 0.0])


def test_build_refuses_what_the_scenario_cannot_take():
    with pytest.raises(CampaignError, match="alpha_5.*fleet of 3"):
        build(RunSpec("paper-r50", (("alpha_5", 0.1),)))
    with pytest.raises(CampaignError, match="unknown scenario"):
        build(RunSpec("paper-r51", ()))


def test_flatten_names_nested_columns():
    assert flatten({"a": {"b": 1, "c": [2.0, {"d": None}]}, "e": "x"}) == \
        {"a.b": 1, "a.c.0": 2.0, "a.c.1.d": pytest.approx(float("nan"), nan_ok=True), "e": "x"}


def test_command_line_without_out_or_listing(capsys):
    with pytest.raises(CampaignError, match="--out"):
        main(parse(["--scenario", "paper-r50"]))
    assert main(parse(["--list-parameters"])) == 0
    listing = capsys.readouterr().out
    assert all(key in listing for key in ("radius_m", "alpha_K", "solver", "target", "gps_sigma_m"))


def test_grid_of_text_values_parsed_from_the_command_line():
    spec = spec_from_args(parse(["--scenario", "paper-r50", "--grid", "solver=ipopt,sqp", "--grid", "n=3,4"]))
    assert sorted((r.values["solver"], r.values["n"]) for r in spec.runs()) == \
        sorted(itertools.product(("ipopt", "sqp"), (3, 4)))
