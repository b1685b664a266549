"""Hostile scenarios (docs/reliability.md, "Refused input"): every numeric field has a
documented range, types are checked before values, and a scenario from --set, a JSON
file or a bundle meets the same checks; each refusal is an InputError naming the field."""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from mission import Scenario, presets
from mission.errors import InputError
from mission.scenario import FIELD_RANGES


@pytest.mark.parametrize("override, field", [
    ("task_cells=5", "task_cells"),                 # the examples, one by one
    ('airframe.mass_kg="x"', "airframe.mass_kg"),
    ("airframe.mass_kg=null", "airframe.mass_kg"),
    ("airframe.mass_kg=1e308", "airframe.mass_kg"),
    ("airframe.mass_kg=Infinity", "airframe.mass_kg"),
    ("speed_mps=1e300", "speed_mps"),
    ("n_drones=300", "n_drones"),
    ("grid_size=100000", "grid_size"),
    ("cell_size_m=1e-300", "cell_size_m"),
    ("battery=NaN", "battery"),                     # and more of the same kinds
    ('battery="1800"', "battery"),
    ("max_steps=1e9", "max_steps"),
    ("max_steps=100000000", "max_steps"),
    ("task_length=true", "task_length"),
    ("altitude_m=-Infinity", "altitude_m"),
    ("airframe.n_rotors=2.5", "airframe.n_rotors"),
    ("airframe.rotor_diameter_m=1e9", "airframe.rotor_diameter_m"),
    ("airframe.air_density=[1]", "airframe.air_density"),
    ("airframe.efficiency={}", "airframe.efficiency"),
    ("reward_mode=3", "reward_mode"),
    ("reward_mode=[\"shared\"]", "reward_mode"),
    ("random_lengths=1", "random_lengths"),
    ("task_cells=[[6],[8],[16],[18]]", "task_cells"),
    ("task_cells=[6.0,8,16,18]", "task_cells"),
    ("n_tasks=300", "n_tasks"),
    ("origin_lon_deg=1e400", "origin_lon_deg"),
    ("name=7", "name"),
    ("airframe=3", "airframe"),
])
def test_each_bad_override_is_an_input_error_naming_the_field(override, field):
    with pytest.raises(InputError) as exc:
        presets.apply_overrides(presets.get("paper-fixed"), [override])
    assert f"'{field}'" in str(exc.value) and "\n" not in str(exc.value)


def test_upper_bounds_name_where_they_come_from():
    with pytest.raises(InputError, match="MAVLink"):
        presets.get("paper-fixed").replace(n_drones=251)
    with pytest.raises(InputError, match="memory"):
        presets.get("paper-fixed").replace(grid_size=129)
    assert presets.get("paper-fixed").replace(n_drones=250, n_tasks=4).n_drones == 250


def test_the_same_checks_from_a_file(tmp_path):
    d = presets.get("paper-fixed").to_dict()
    for field, value in (("n_drones", 300), ("grid_size", 100000), ("cell_size_m", 1e-300)):
        (tmp_path / "s.json").write_text(json.dumps({**d, field: value}))
        with pytest.raises(InputError, match=f"'{field}'"):
            presets.get(str(tmp_path / "s.json"))
    d["airframe"] = {**d["airframe"], "mass_kg": None}
    (tmp_path / "s.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="airframe.mass_kg"):
        presets.get(str(tmp_path / "s.json"))


@pytest.mark.parametrize("text, words", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"a": ' * 50_000 + "1" + "}" * 50_000, "nested too deeply"),
    ("1" * 10_000, "not valid"),                        # an integer of 10 000 digits
    (" " * 2_000_000, "larger than"),
    ('{"airframe": 5}', "'airframe'"),
    ('{"airframe": {"mass": 1}}', "unknown airframe field"),
    ('{"n_drones": 300}', "'n_drones'"),
])
def test_hostile_json_is_refused_cleanly(text, words):
    with pytest.raises(InputError, match=words):
        Scenario.from_json(text)


def test_every_numeric_field_has_a_finite_documented_range():
    numeric = {f for f, v in presets.get("paper-fixed").to_dict().items()
               if isinstance(v, (int, float)) and not isinstance(v, bool) and f != "schema_version"}
    numeric |= {f"airframe.{k}" for k in presets.get("paper-fixed").to_dict()["airframe"]}
    assert numeric == set(FIELD_RANGES)
    for rng in FIELD_RANGES.values():
        assert math.isfinite(rng.low) and math.isfinite(rng.high) and rng.low < rng.high
    ranges = Scenario.field_ranges()
    assert ranges["n_drones"] == "integer in [1, 250]" and ranges["airframe.efficiency"] == "finite number in [0.01, 1]"


def test_every_preset_is_inside_the_ranges():
    for name in presets.names():
        s = presets.get(name)
        assert Scenario.from_dict(s.to_dict()) == s


# ----------------------------------------------------------------------------- fuzz
_values = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.integers(-5, 40), max_size=6),
                    st.dictionaries(st.text(max_size=5), st.floats(), max_size=3))


@settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.dictionaries(st.sampled_from(sorted(presets.get("paper-fixed").to_dict()) + ["bogus"]), _values, max_size=6),
       st.dictionaries(st.sampled_from(["mass_kg", "rotor_diameter_m", "n_rotors", "pitch_rad", "efficiency",
                                        "air_density", "x"]), _values, max_size=3))
@pytest.mark.slow
def test_random_scenario_dicts_are_a_valid_scenario_or_an_input_error(changes, airframe):
    d = presets.get("paper-fixed").to_dict()
    d.update(changes)
    if airframe and isinstance(d.get("airframe"), dict):
        d["airframe"] = {**d["airframe"], **airframe}
    try:
        s = Scenario.from_dict(d)
    except InputError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 400
        return
    # a valid scenario is usable: its derived numbers are finite and it round-trips
    assert math.isfinite(s.step_seconds) and math.isfinite(s.joules_per_unit) and s.joules_per_unit > 0
    assert Scenario.from_json(s.to_json()) == s


_in_range = {name: (st.integers(int(r.low), int(r.high)) if r.kind is int else
                    st.floats(r.low, r.high, exclude_min=r.low_open, exclude_max=r.high_open))
             for name, r in FIELD_RANGES.items() if name.startswith("airframe.") or name in ("speed_mps", "cell_size_m")}


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.fixed_dictionaries(_in_range))
def test_every_airframe_and_speed_inside_the_ranges_gives_finite_energy(values):
    """The power model holds across the whole documented box (slow flight included:
    its fixed point used to oscillate there, mission/energy.py)."""
    af = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("airframe.")}
    s = presets.get("paper-fixed").replace(airframe=af, speed_mps=values["speed_mps"], cell_size_m=values["cell_size_m"])
    for v in (s.step_seconds, s.joules_per_unit, s.hover_watts, s.forward_watts, s.unit_watts, s.battery_wh):
        assert math.isfinite(v) and v > 0
