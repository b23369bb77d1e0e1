"""A third-party plugin, really installed: ``tests/example_plugin`` (distribution
``spm-example-plugin``) is built and installed with pip into a folder of its own, and the real
``spm`` CLI, run in subprocesses with that folder on ``PYTHONPATH``, finds it through its
``spm`` entry point (``importlib.metadata`` reads the installed ``dist-info``). Without the folder
on the path the plugin is not installed, and workflows that use it are invalid.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from conftest import Result, events, run_spm

import spm.plugins
from spm.hookspecs import hookimpl
from spm.plugins.registry import RegistryError

ROOT = Path(__file__).resolve().parents[1]
PLUGIN_SRC = ROOT / "tests" / "example_plugin"
DIST = "spm-example-plugin"
ENTRY_POINT = "example"
BUILTINS = set(spm.plugins.DEFAULT_PLUGINS)

slow = pytest.mark.slow
"""Every test that needs the plugin installed: building and installing it takes about 10 s."""


# --------------------------------------------------------------------------- installing


@pytest.fixture(scope="session")
def plugin_site(tmp_path_factory) -> Path:
    """A folder the example plugin is pip-installed into (``--target``), built from a copy of its source.

    The build is offline (``--no-build-isolation``): the test extra brings setuptools >= 70.1,
    which builds wheels by itself.
    """
    base = tmp_path_factory.mktemp("example_plugin")
    src = base / "src"
    # build from a copy, so that the build leaves no build/ or *.egg-info in the source tree
    shutil.copytree(PLUGIN_SRC, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    site = base / "site"
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "--disable-pip-version-check", "--no-input"]
    cmd += ["--no-build-isolation", "--target", str(site), str(src)]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PIP_REQUIRE_VIRTUALENV")}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=base, timeout=300)
    if proc.returncode != 0:
        pytest.fail(f"pip could not install {DIST}:\n{proc.stdout}\n{proc.stderr}")
    dist_infos = list(site.glob("spm_example_plugin-0.1.0.dist-info"))
    assert dist_infos, f"no dist-info in {sorted(p.name for p in site.iterdir())}"
    return site


# --------------------------------------------------------------------------- running spm


def spm_cli(*args, site: Path | None, cwd: Path, autoload: bool = True) -> Result:
    """Run the real CLI; the plugin is installed iff ``site`` is given."""
    env = {"PYTHONPATH": str(site)} if site is not None else {}
    if not autoload:
        env["SPM_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    return run_spm(*args, cwd=cwd, env=env, unset=("PYTHONPATH", "SPM_DISABLE_PLUGIN_AUTOLOAD"))


def line_of(text: str, needle: str) -> int:
    """1-based line of the only line of ``text`` containing ``needle``."""
    lines = [i for i, line in enumerate(text.splitlines(), start=1) if needle in line]
    assert len(lines) == 1, f"{needle!r} is on lines {lines}"
    return lines[0]


# Two arms as in workflows/cholecystectomy.yaml: psm2 retracts and holds, psm1 palpates the
# exposed tissue (after checking the camera view), then sweeps a circle around a point.
WORKFLOW = """\
spm: 1
procedure:
  id: palpation_demo
  name: Palpate the tissue exposed by a retraction
  phases:
    - id: exposure
      name: Expose and palpate
      subtasks:
        - id: look
          name: Identify the tissue to palpate
          performed_by: surgeon
        - id: hold_tissue
          type: retraction
          arm: psm2
          params: {grasp_point_mm: [10, -5, -120], pull_mm: [0, 12, 8], speed_mm_s: 15}
        - id: palpate
          name: Press on the exposed tissue
          type: palpation
          arm: psm1
          after: [hold_tissue]
          params:
            point_mm: [5, 5, -100]
            depth_mm: 2
            speed_mm_s: 10
            press_speed_mm_s: 1
            dwell_s: 0.5
            camera: stereo
            texture_threshold: TEXTURE_THRESHOLD
        - id: sweep
          type: sequence
          arm: psm1
          after: [palpate]
          primitives:
            - move_to: {position_mm: [0, 0, -100], speed_mm_s: 10}
            - circle: {radius_mm: 8, waypoints: 12, speed_mm_s: 5}
            - retreat: {speed_mm_s: 20}
        - id: check
          name: Check the result
          performed_by: surgeon
setup:
  backend: dry-run
  arms:
    psm1:
      tool: large_needle_driver
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: keep, retreat: true, speed_mm_s: 10}
    psm2:
      tool: large_needle_driver
      workspace: {yaw_deg: [-60, 60], pitch_deg: [-45, 45], insertion_mm: [25, 200]}
      speed_limits: {linear_mm_s: 30, jaw_deg_s: 90}
      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}
      safe_stop: {jaw: open, retreat: true, speed_mm_s: 10}
  cameras:
    stereo: {image_size_px: [320, 240], focal_px: 400, baseline_mm: 5}
  backends:
    dry-run: {tracking_noise_mm: 0.05}
"""

PALPATION_PRIMITIVES = ["move_to", "move_to", "penetrate", "hold", "pull_out", "retreat"]


def write_workflow(tmp_path: Path, texture_threshold: float = 100.0, name: str = "palpation.yaml") -> Path:
    path = tmp_path / name
    path.write_text(WORKFLOW.replace("TEXTURE_THRESHOLD", repr(float(texture_threshold))))
    return path


# --------------------------------------------------------------------------- spm plugins


@slow
def test_plugins_lists_the_installed_distribution_and_what_it_registers(plugin_site, tmp_path):
    res = spm_cli("plugins", "--json", site=plugin_site, cwd=tmp_path)
    assert res.code == 0, res.err
    rows = {row["name"]: row for row in res.json()}
    assert ENTRY_POINT in rows, rows
    row = rows[ENTRY_POINT]
    assert row["distribution"] == DIST
    assert row["version"] == "0.1.0"
    assert row["builtin"] is False
    assert row["registers"] == {"subtask": ["palpation"], "primitive": ["circle"], "perception": ["image_stats"]}
    # the built-ins are still there, and nothing else claims the plugin's names
    assert BUILTINS <= set(rows)
    assert all(rows[name]["builtin"] for name in BUILTINS)
    others = [row["registers"] for name, row in rows.items() if name != ENTRY_POINT]
    assert not any({"palpation", "circle", "image_stats"} & set(sum(r.values(), [])) for r in others)

    text = spm_cli("plugins", site=plugin_site, cwd=tmp_path)
    assert text.code == 0, text.err
    assert f"{ENTRY_POINT} ({DIST} 0.1.0)" in text.out
    assert "subtask: palpation" in text.out and "primitive: circle" in text.out and "perception: image_stats" in text.out


@slow
def test_autoload_disabled_loads_only_the_builtins(plugin_site, tmp_path):
    res = spm_cli("plugins", "--json", site=plugin_site, cwd=tmp_path, autoload=False)
    assert res.code == 0, res.err
    rows = res.json()
    names = {row["name"] for row in rows}
    assert names == BUILTINS
    assert all(row["builtin"] and row["distribution"] is None for row in rows)
    assert not any(row["distribution"] == DIST for row in rows)
    assert any("retraction" in row["registers"].get("subtask", []) for row in rows)
    assert any("move_to" in row["registers"].get("primitive", []) for row in rows)
    assert any("blunt_dissection" in row["registers"].get("subtask", []) for row in rows)  # a built-in too

    missing = spm_cli("describe", "palpation", site=plugin_site, cwd=tmp_path, autoload=False)
    assert missing.code == 2
    assert "nothing is registered as 'palpation'" in missing.err


# --------------------------------------------------------------------------- spm describe


@slow
def test_describe_palpation_gives_its_params_schema_and_state_machine(plugin_site, tmp_path):
    res = spm_cli("describe", "palpation", "--json", site=plugin_site, cwd=tmp_path)
    assert res.code == 0, res.err
    info = res.json()
    assert info["kind"] == "subtask" and info["name"] == "palpation" and info["plugin"] == ENTRY_POINT
    assert info["accepts_primitives"] is False and info["holds_tissue"] is False
    schema = info["params_schema"]
    assert schema["required"] == ["point_mm"]
    props = schema["properties"]
    assert {"point_mm", "depth_mm", "speed_mm_s", "dwell_s", "camera"} <= set(props)
    assert props["point_mm"]["type"] == "array" and props["point_mm"]["minItems"] == props["point_mm"]["maxItems"] == 3
    assert props["depth_mm"]["exclusiveMinimum"] == 0
    assert schema["additionalProperties"] is False

    diagram = info["state_machine"]
    assert "stateDiagram-v2" in diagram
    assert "title: palpation" in diagram
    for edge in (
        "[*] --> approach",
        "approach --> palpate: at_surface",
        "palpate --> withdraw: palpated",
        "withdraw --> done: withdrawn",
        "approach --> safe_stop: fail | abort | refuse",  # the safety tail the engine adds
        "safe_stop --> refused: stopped [outcome_refused]",
    ):
        assert edge in diagram, diagram


@slow
def test_describe_the_primitive_and_the_perception_component(plugin_site, tmp_path):
    circle = spm_cli("describe", "circle", "--json", site=plugin_site, cwd=tmp_path)
    assert circle.code == 0, circle.err
    info = circle.json()
    assert info["kind"] == "primitive" and info["plugin"] == ENTRY_POINT and info["needs_jaw"] is False
    assert info["params_schema"]["required"] == ["radius_mm"]
    assert info["params_schema"]["properties"]["waypoints"]["minimum"] == 3

    stats = spm_cli("describe", "image_stats", "--json", site=plugin_site, cwd=tmp_path)
    assert stats.code == 0, stats.err
    info = stats.json()
    assert info["kind"] == "perception" and info["plugin"] == ENTRY_POINT
    assert "texture_threshold" in info["params_schema"]["properties"]


# --------------------------------------------------------------------------- workflows


@slow
def test_a_workflow_using_the_plugin_validates_and_runs(plugin_site, tmp_path):
    path = write_workflow(tmp_path)
    valid = spm_cli("validate", path, site=plugin_site, cwd=tmp_path)
    assert valid.code == 0, valid.err
    assert "palpate: palpation on psm1, 6 primitives checked after hold_tissue" in valid.out
    assert "sweep: sequence on psm1, 3 primitives checked after palpate" in valid.out

    out = tmp_path / "run"
    res = spm_cli("run", path, "--out", out, "--seed", "3", site=plugin_site, cwd=tmp_path)
    assert res.code == 0, res.out + res.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "succeeded", summary
    by_id = {s["id"]: s for s in summary["subtasks"]}
    assert by_id["palpate"]["type"] == "palpation" and by_id["palpate"]["status"] == "succeeded"
    assert by_id["sweep"]["status"] == "succeeded"
    # approach 10 mm at 10 mm/s, 10 mm at 5 mm/s, press 2 mm at 1 mm/s, dwell 0.5 s, ...
    assert by_id["palpate"]["duration_s"] > 1 + 2 + 2 + 0.5

    evs = events(out)
    mine = [e for e in evs if e.get("subtask") == "palpate"]
    # its own states, in order, through the machine the engine built
    states = [e["state"] for e in mine if e["type"] == "state"]
    assert states == ["approach", "palpate", "withdraw", "done"]
    # the view was checked before anything moved
    perception = [e for e in mine if e["type"] == "perception"]
    assert len(perception) == 1 and perception[0]["component"] == "image_stats"
    assert perception[0]["confidence"] == 1.0 and perception[0]["laplacian_var"] > 100
    first_command = next(i for i, e in enumerate(mine) if e["type"] == "command")
    assert mine.index(perception[0]) < first_command
    # its primitives and the commands they sent to psm1
    assert [e["primitive"] for e in mine if e["type"] == "primitive"] == PALPATION_PRIMITIVES
    commands = [e for e in mine if e["type"] == "command"]
    assert {e["arm"] for e in commands} == {"psm1"}
    assert [e["step"] for e in commands] == ["move_to", "move_to", "penetrate", "hold", "pull_out", "retreat"]
    assert [e["command"] for e in commands].count("move_cp") == 5
    dwell = next(e for e in commands if e["command"] == "hold")
    assert dwell["duration_s"] == 0.5
    press = next(e for e in commands if e["step"] == "penetrate")
    assert press["speed_mm_s"] == 1.0
    # the surface point is along the shaft: pressing 2 mm beyond it goes 2 mm deeper along it
    point = np.array([5.0, 5.0, -100.0])
    deep = point + 2.0 * point / np.linalg.norm(point)
    assert np.allclose(press["target"]["position_mm"], deep, atol=0.3)  # planned from the measured (noisy) pose
    palpation = next(e for e in mine if e["type"] == "palpation")
    assert abs(palpation["depth_reached_mm"] - 2.0) < 0.5  # measured, with 0.05 mm tracking noise

    # the circle primitive: out to the circle, 12 waypoints around it, back to the centre
    sweep = [e for e in evs if e.get("subtask") == "sweep" and e["type"] == "command" and e["primitive"] == "circle"]
    assert [e["step"] for e in sweep] == ["circle_out"] + [f"circle_{k}" for k in range(1, 13)] + ["circle_back"]
    # centred on the measured tip position (0.05 mm tracking noise around the move_to target)
    centre = np.array(sweep[-1]["target"]["position_mm"])
    assert np.allclose(centre, [0.0, 0.0, -100.0], atol=0.3)
    for e in sweep[1:-1]:
        p = np.array(e["target"]["position_mm"])
        assert abs(np.linalg.norm(p[:2] - centre[:2]) - 8.0) < 1e-3 and abs(p[2] - centre[2]) < 1e-3
    assert np.allclose(sweep[-2]["target"]["position_mm"], centre + [8.0, 0.0, 0.0], atol=1e-3)


@slow
def test_a_poor_camera_view_refuses_before_anything_moves(plugin_site, tmp_path):
    path = write_workflow(tmp_path, texture_threshold=1e9)
    out = tmp_path / "run"
    res = spm_cli("run", path, "--out", out, "--seed", "3", site=plugin_site, cwd=tmp_path)
    assert res.code == 1, res.out + res.err
    summary = json.loads((out / "summary.json").read_text())
    by_id = {s["id"]: s for s in summary["subtasks"]}
    assert summary["status"] == "refused"
    assert by_id["palpate"]["status"] == "refused"
    assert "image_stats confidence 0.00 is below 0.5" in by_id["palpate"]["reason"]
    assert "Laplacian variance" in by_id["palpate"]["reason"]
    assert by_id["sweep"]["status"] == "skipped"
    mine = [e for e in events(out) if e.get("subtask") == "palpate"]
    assert not [e for e in mine if e["type"] in ("primitive", "command")]
    assert [e["state"] for e in mine if e["type"] == "state"] == ["approach", "safe_stop", "refused"]


@slow
@pytest.mark.parametrize("how", ["not installed", "autoload disabled"])
def test_without_the_plugin_the_workflow_is_invalid(plugin_site, tmp_path, how):
    path = write_workflow(tmp_path)
    text = path.read_text()
    site, autoload = (None, True) if how == "not installed" else (plugin_site, False)
    type_line = line_of(text, "type: palpation")
    type_col = text.splitlines()[type_line - 1].index("palpation") + 1  # the mark is on the value
    circle_line = line_of(text, "- circle:")

    res = spm_cli("validate", path, site=site, cwd=tmp_path, autoload=autoload)
    assert res.code == 2, res.out + res.err
    errors = res.err.splitlines()
    assert f"{path}:{type_line}:{type_col}: error: procedure.phases[0].subtasks[2].type: unknown subtask type 'palpation'" in [
        e.split(" (")[0] for e in errors
    ], res.err
    assert any(e.startswith(f"{path}:{circle_line}:") and "unknown primitive 'circle'" in e for e in errors), res.err
    assert errors[-1] == "2 errors; nothing was run"


# --------------------------------------------------------------------------- the plugin in-process


@pytest.fixture
def example_module(plugin_site, monkeypatch):
    """The installed ``spm_example_plugin.plugin`` module, imported in this process."""
    monkeypatch.syspath_prepend(str(plugin_site))
    module = importlib.import_module("spm_example_plugin.plugin")
    assert Path(module.__file__).is_relative_to(plugin_site)
    yield module
    for name in [n for n in sys.modules if n == "spm_example_plugin" or n.startswith("spm_example_plugin.")]:
        del sys.modules[name]


def _copy_of(module: types.ModuleType, name: str) -> types.ModuleType:
    """A second plugin object with the same hook implementations (a copy of the plugin)."""
    copy = types.ModuleType(name)
    for attr in ("spm_register_subtasks", "spm_register_primitives", "spm_register_perception"):
        setattr(copy, attr, getattr(module, attr))
    return copy


def test_a_second_plugin_registering_a_builtin_name_is_an_error_naming_both():
    from spm_builtins.primitives.motion import MoveTo

    second = types.ModuleType("second_move_to")

    @hookimpl
    def spm_register_primitives(register):
        register(MoveTo())

    second.spm_register_primitives = spm_register_primitives
    pm = spm.plugins.new_plugin_manager(load_entry_points=False)
    pm.register(second, name="second_move_to")
    with pytest.raises(RegistryError) as exc:
        spm.plugins.build_registry(pm)
    message = str(exc.value)
    assert "primitive 'move_to' is registered twice" in message
    assert "'spm_builtins.primitives.plugin'" in message and "'second_move_to'" in message


@slow
def test_two_copies_of_the_example_plugin_are_an_error_naming_both(example_module):
    pm = spm.plugins.new_plugin_manager(load_entry_points=False)
    pm.register(example_module, name=ENTRY_POINT)
    registry = spm.plugins.build_registry(pm)  # one copy is fine
    assert registry.by_plugin(ENTRY_POINT) == {"subtask": ["palpation"], "primitive": ["circle"], "perception": ["image_stats"]}

    pm.register(_copy_of(example_module, "example_copy"), name="example_copy")
    with pytest.raises(RegistryError) as exc:
        spm.plugins.build_registry(pm)
    message = str(exc.value)
    assert "subtask 'palpation' is registered twice" in message
    assert f"'{ENTRY_POINT}'" in message and "'example_copy'" in message


@slow
def test_image_stats_confidence_follows_the_texture(example_module):
    stats = example_module.ImageStats()
    params = stats.Params(texture_threshold=100.0)

    flat = types.SimpleNamespace(left=np.full((60, 80, 3), 90, dtype=np.uint8))
    result = stats.process(flat, params)
    assert result.confidence == 0.0 and not result.accepted(0.5)
    assert result.data["mean_intensity"] == pytest.approx(90.0)
    assert "(Laplacian variance 0.0) below 100" in result.reason

    board = (np.indices((60, 80)).sum(axis=0) % 2 * 200 + 20).astype(np.uint8)  # a fine checkerboard
    result = stats.process(types.SimpleNamespace(left=board), params)
    assert result.confidence == 1.0 and result.accepted(0.99) and result.reason is None
    assert result.data["mean_intensity"] == pytest.approx(120.0)
    assert result.data["laplacian_var"] > 100.0

    half = stats.process(types.SimpleNamespace(left=board), stats.Params(texture_threshold=2 * result.data["laplacian_var"]))
    assert half.confidence == pytest.approx(0.5) and half.reason is not None
    assert half.to_json()["component"] == "image_stats"
