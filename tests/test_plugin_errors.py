"""A broken third-party plugin is named in a clear error, exit 2, no traceback."""

from conftest import run_spm


def _fake_dist(site, module_body: str | None):
    info = site / "spm_broken-1.2.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: spm-broken\nVersion: 1.2\n")
    (info / "entry_points.txt").write_text("[spm]\nbroken = spm_broken_mod\n")
    if module_body is not None:
        (site / "spm_broken_mod.py").write_text(module_body)


def test_plugin_that_fails_to_import_is_named(tmp_path):
    _fake_dist(tmp_path, None)
    res = run_spm("plugins", env={"PYTHONPATH": str(tmp_path)})
    assert res.code == 2
    assert "plugin 'broken' (spm_broken_mod) from spm-broken 1.2 failed to load: ModuleNotFoundError" in res.err
    assert "SPM_DISABLE_PLUGIN_AUTOLOAD=1" in res.err and "Traceback" not in res.err
    ok = run_spm("plugins", env={"PYTHONPATH": str(tmp_path), "SPM_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert ok.code == 0 and "spm-broken" not in ok.out


def test_plugin_whose_hook_raises_is_named(tmp_path):
    _fake_dist(
        tmp_path,
        "from spm.hookspecs import hookimpl\n\n@hookimpl\ndef spm_register_primitives(register):\n    raise RuntimeError('boom')\n",
    )
    res = run_spm("validate", "workflows/cholecystectomy.yaml", env={"PYTHONPATH": str(tmp_path)})
    assert res.code == 2
    assert "plugin 'broken' failed in spm_register_primitives: RuntimeError: boom" in res.err


def test_hookimpl_with_unknown_argument_is_rejected(tmp_path):
    _fake_dist(tmp_path, "from spm.hookspecs import hookimpl\n\n@hookimpl\ndef spm_register_primitives(register, extra):\n    pass\n")
    res = run_spm("plugins", env={"PYTHONPATH": str(tmp_path)})
    assert res.code == 2 and "does not match the hook specs" in res.err


def test_a_params_model_pydantic_cannot_build_is_named_not_an_internal_error():
    """Models are built on first use (``defer_build``), so a plugin's model that pydantic cannot
    build fails when a workflow first uses it: that is a diagnostic naming the model, not exit 3."""
    from spm.model.schema_errors import validate_model
    from spm.model.workflow import StrictModel

    class Opaque:  # no pydantic schema for it, and arbitrary types are not allowed
        pass

    class BrokenParams(StrictModel):
        thing: Opaque

    errors: list = []
    assert validate_model(BrokenParams, {"thing": 1}, ("subtasks", "s", "params"), errors) is None
    assert len(errors) == 1
    message = str(errors[0])
    assert f"{__name__}.test_a_params_model_pydantic_cannot_build_is_named_not_an_internal_error.<locals>.BrokenParams" in message
    assert "cannot be built" in message and "PydanticSchemaGenerationError" in message and "subtasks.s.params" in message
