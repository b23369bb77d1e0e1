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
