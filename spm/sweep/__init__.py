"""Evaluation campaigns: ``spm sweep SPEC.yaml -o DIR`` runs a workflow over a distribution of
scenes and parameters, one whole run per sample, on a local process pool or a Ray cluster.

- :mod:`spm.sweep.spec` reads and checks the SPEC (file, line and field in every error);
- :mod:`spm.sweep.sampling` draws the samples (grid, choice, cycle, uniform, normal, log-uniform,
  integers; stratified where asked) and names them deterministically;
- :mod:`spm.sweep.variant` writes a sample's workflow (dotted paths, derived values);
- :mod:`spm.sweep.functions` the derive and measure functions plugins register
  (``spm_register_sweep_functions``), and the built-in generic ones;
- :mod:`spm.sweep.sample` runs one sample in a worker (validate, engine, report, measures);
- :mod:`spm.sweep.table` the results table (Parquet parts, one per sample, and exports);
- :mod:`spm.sweep.executors` the process pool and the Ray executor;
- :mod:`spm.sweep.progress` the terminal progress; :mod:`spm.sweep.page` ``DIR/sweep.html``;
- :mod:`spm.sweep.campaign` ties them together: :func:`~spm.sweep.campaign.run_sweep`.

Importing this package imports nothing heavy (the plugin loader imports
:mod:`spm.sweep.functions` on every ``spm`` command).
"""
