"""The parameter spec (hvts_ros/parameters.py) and what comes from it agree: config/engine.yaml's
comments and values, docs/parameters.md, the `hvts` flags' bounds, choices and defaults, the
README's verdict table, and the cores' own checks (cylinders [1, 16] and valves_per_cylinder 2 or
4 written once: valves_per_cylinder = 3 was accepted by the ECU and refused by joint_state_node;
`--rpm` was 100..9000 against the crank's 0..9000)."""
import math
import re
from pathlib import Path

import pytest
import yaml

from hvts_ros import cli
from hvts_ros.model.params import ParameterError
from hvts_ros.parameters import (CRANK, CYLINDERS, NODES, ROS_BUILTIN, VALVES_PER_CYLINDER, node_spec, render_docs,
                                 render_yaml, section_params, yaml_params)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'engine.yaml'


def _flat(d, prefix=''):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f'{prefix}{k}.')
        else:
            yield f'{prefix}{k}', v


def test_every_default_passes_its_own_check_and_every_number_has_a_unit_or_is_a_count():
    for node in NODES:
        for name, p in node_spec(node).items():
            assert p.check(p.default) == p.default, (node, name)
            assert p.description, (node, name)
            if p.type == 'float' and not name.startswith('cylinder.trace'):
                assert p.unit, (node, name, 'a float parameter without its unit')
            if p.lo is not None:
                assert p.lo <= p.hi, (node, name)


@pytest.mark.parametrize('node', NODES)
def test_a_value_outside_the_spec_is_refused_naming_parameter_value_and_range(node):
    checked = 0
    for name, p in node_spec(node).items():
        if p.lo is not None:
            bad = p.hi + 1 if p.type == 'int' else p.hi * 2 + 1.0
            with pytest.raises(ParameterError) as e:
                p.check(bad)
            text = str(e.value)
            assert f"'{name}'" in text and repr(bad) in text and f'{p.hi}]' in text, text
            with pytest.raises(ParameterError):
                p.check(math.nan) if p.type == 'float' else p.check(1.5)
            checked += 1
        elif p.choices:
            with pytest.raises(ParameterError) as e:
                p.check('no_such_value')
            assert f"'{name}'" in str(e.value) and all(repr(c) in str(e.value) for c in p.choices)
            checked += 1
        elif p.type == 'bool':
            with pytest.raises(ParameterError):
                p.check(1)
    assert checked


def test_shipped_config_comments_come_from_the_spec():
    text = CONFIG.read_text()
    assert render_yaml(text) == text, 'run `python -m hvts_ros.parameters` (config/engine.yaml)'


def test_shipped_config_values_are_allowed_by_the_spec_of_their_node():
    data = yaml.safe_load(CONFIG.read_text())
    seen = 0
    for section, body in data.items():
        spec = section_params(section)
        for name, value in _flat(body['ros__parameters']):
            assert name in spec, (section, name)
            p = spec[name]
            if p.type == 'float' and isinstance(value, (int, str)):
                value = float(value)  # (rcl reads 15.0e6 as a double, PyYAML as a string)
            p.check(value)
            seen += 1
    # and the line parser of render_yaml sees the same parameters as YAML does
    assert seen == sum(1 for _ in yaml_params(CONFIG.read_text()))


def test_a_config_line_that_names_no_parameter_of_its_node_is_refused():
    with pytest.raises(ParameterError, match=r"'engine_speed' = '3000.0' is invalid: allowed a parameter of /\*\*/"):
        render_yaml('/**/crank_node:\n  ros__parameters:\n    engine_speed: 3000.0   # [rpm]\n')
    with pytest.raises(ParameterError, match="'piston_diameter'"):  # a plant's, not the ECU's
        render_yaml('/**/ecu_node:\n  ros__parameters:\n    piston_diameter: 0.01\n')


def test_docs_parameters_md_is_generated_from_the_spec():
    text = (ROOT / 'docs' / 'parameters.md').read_text()
    assert text == render_docs(), 'run `python -m hvts_ros.parameters` (docs/parameters.md)'
    for node in NODES:  # each parameter's row, its range and whether it is set at start
        for name, p in node_spec(node).items():
            assert re.search(rf'^\| `{re.escape(name)}` \| {re.escape(p.type)} \|.*\| '
                             rf'{"start" if p.read_only else "run time"} \|', text, re.M), (node, name)


def test_the_bench_flags_take_the_bounds_choices_and_defaults_of_their_parameters():
    ap = cli.build_parser()
    bench = next(a for a in ap._subparsers._group_actions[0].choices.values() if a.prog.endswith('bench'))
    actions = {o: a for a in bench._actions for o in a.option_strings}
    assert cli.BENCH_FLAGS['--rpm'] is CRANK['engine_speed_rpm']
    for flag, p in cli.BENCH_FLAGS.items():
        a = actions[flag]
        assert a.default == p.default, flag
        if p.choices:
            assert list(a.choices) == list(p.choices), flag
            with pytest.raises(ParameterError, match=re.escape(f"'{flag}'")):
                cli.check_flag(flag, 'no_such' if p.type == 'str' else 3)
            continue
        assert cli.check_flag(flag, p.hi) == p.hi
        beyond = p.hi + 1 if p.type == 'int' else p.hi * 1.001
        with pytest.raises(ParameterError) as e:
            cli.check_flag(flag, beyond)
        assert f"'{flag}'" in str(e.value) and str(p.hi) in str(e.value)
        if flag in cli.OPEN_BELOW:  # (lo, hi]: the bench needs the engine turning
            with pytest.raises(ParameterError, match=re.escape(cli.OPEN_BELOW[flag])):
                cli.check_flag(flag, p.lo)
            assert cli.check_flag(flag, p.lo + 1e-3) == p.lo + 1e-3
            assert f'({p.lo:g}, {p.hi:g}]' in _range_text(a)
        else:
            assert cli.check_flag(flag, p.lo) == p.lo
            assert f'[{p.lo:g}, {p.hi:g}]' in _range_text(a) or not p.type == 'int' and p.lo is None, (flag, a.help)


def _range_text(action) -> str:
    """The range a flag's help shows: its Bounded type's (argparse checks it), else its help text."""
    return action.type.range() if isinstance(action.type, cli.Bounded) else action.help


@pytest.mark.parametrize('argv, text', [
    (['bench', '--rpm', '9001'], "'--rpm' = 9001.0"),
    (['bench', '--rpm', '0'], "'--rpm' = 0.0"),
    (['bench', '--cylinders', '17'], "'--cylinders' = 17"),
    (['bench', '--real-time-factor', '101'], "'--real-time-factor' = 101.0"),
    (['view', '--cylinders', '0'], "'--cylinders' = 0"),
])
def test_hvts_refuses_a_flag_outside_its_parameter_with_exit_code_2(argv, text, capsys, tmp_path):
    try:  # (argparse refuses a flag's range, cmd_bench what needs the others: exit code 2 either way)
        code = cli.main(argv + (['--out', str(tmp_path / 'o')] if argv[0] == 'bench' else []))
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert text in err and 'allowed' in err
    assert not (tmp_path / 'o').exists()  # refused before anything is made


def test_the_readme_verdict_table_names_the_flags_with_their_defaults():
    ap = cli.build_parser()
    bench = next(a for a in ap._subparsers._group_actions[0].choices.values() if a.prog.endswith('bench'))
    defaults = {o: a.default for a in bench._actions for o in a.option_strings}
    rows = re.findall(r'^\|.*\| `(--[a-z-]+)` \(([^)]*)\) \|$', (ROOT / 'README.md').read_text(), re.M)
    assert len(rows) == 4
    for flag, default in rows:
        assert str(defaults[flag]) == default, (flag, default, defaults[flag])


def test_cylinders_and_valves_per_cylinder_are_checked_once_for_every_core():
    from hvts_ros.ecu import EcuCore
    from hvts_ros.plant import PlantCore
    for bad in (0, 17):
        for make in (lambda: EcuCore(cylinders=bad), lambda: PlantCore('cyl1_intake1', n_cylinders=bad),
                     lambda: cli.check_flag('--cylinders', bad), lambda: CYLINDERS.check(bad)):
            with pytest.raises(ParameterError, match=r"'(--)?cylinders' = .*\[1, 16\]"):
                make()
    from hvts_ros.harness import EngineGraph
    for make in (lambda: EcuCore(cylinders=1, valves_per_cylinder=3),
                 lambda: EngineGraph.check_arguments(cylinders=1, valves_per_cylinder=3)):
        with pytest.raises(ParameterError, match="'valves_per_cylinder' = 3 is invalid: allowed 2 or 4"):
            make()
    with pytest.raises(ParameterError, match=r"'cylinders' = 17 .*\[1, 16\]"):
        EngineGraph.check_arguments(cylinders=17)
    assert VALVES_PER_CYLINDER.nodes == ('ecu_node', 'joint_state_node')
    for node in VALVES_PER_CYLINDER.nodes:
        assert node_spec(node)['valves_per_cylinder'].choices == (2, 4)


def test_the_cores_take_their_tables_from_the_spec():
    from hvts_ros import crank, plant
    from hvts_ros.ecu import core, monitors
    from hvts_ros import parameters
    assert plant.SETTINGS is parameters.PLANT_SETTINGS and monitors.MONITOR is parameters.MONITOR
    assert core.LOOP is parameters.LOOP and crank.CRANK is parameters.CRANK
    spec = node_spec('plant_node')
    for k in plant.SETTINGS:
        assert spec[k] is plant.SETTINGS[k] and not spec[k].read_only  # each takes effect when set
    # every node parameter is declared by its node only; rclpy's own are not in node_spec
    for node in NODES:
        assert not set(ROS_BUILTIN) & set(node_spec(node))
        assert all(node in p.nodes for p in node_spec(node).values()), node


def test_an_integer_list_parameter_checks_each_entry():
    p = node_spec('ecu_node')['start_gate_subscribers']
    assert p.type == 'int[]' and p.check([2, 3]) == [2, 3] and p.check([]) == []
    for bad in ([1.5], [-1], [1001], 'abc', [True], 3):
        with pytest.raises(ParameterError, match="'start_gate_subscribers'.*list of integers in \\[0, 1000\\]"):
            p.check(bad)


@pytest.mark.parametrize('processes,per_process,cylinders,vpc,counts', [
    (False, 1, 4, 4, [1, 1, 1, 1]),   # in process: one subscription per cylinder for its plants
    (True, 1, 1, 4, [4]),             # a plant_node per valve
    (True, 16, 4, 4, [1, 1, 1, 1]),   # one plant_container
    (True, 5, 4, 4, [1, 2, 2, 2]),    # containers of 5: cyl2..4 span two of them
    (True, 3, 2, 2, [1, 2])])
def test_the_ecu_start_gate_counts_each_cylinders_plant_processes(processes, per_process, cylinders, vpc, counts):
    """The harness's start_gate_subscribers for the ECU (before the recorder's one more): per
    cylinder, the plant processes with a valve of it, in the order the harness groups them."""
    from types import SimpleNamespace

    from hvts_ros.engine import valve_ids
    from hvts_ros.harness import EngineGraph
    g = SimpleNamespace(ids=list(valve_ids(cylinders, vpc)))
    assert EngineGraph._command_readers(g, EngineGraph._plant_groups(g, processes, per_process)) == counts
