"""Test helpers for plugin authors: :mod:`spm.testing.backend_conformance` checks a backend plugin
against the contract of :mod:`spm.backend`."""
