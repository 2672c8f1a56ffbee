"""docs/testing.md lists exactly the mutations that scripts/mutations.py applies."""

from __future__ import annotations

import importlib.util
import sys

from tests.conftest import ROOT


def _script():
    spec = importlib.util.spec_from_file_location("mutations", ROOT / "scripts" / "mutations.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look themselves up there
    spec.loader.exec_module(module)
    return module


def test_docs_list_the_mutations_the_script_applies():
    assert _script().table() in (ROOT / "docs" / "testing.md").read_text()


def test_every_mutation_breaks_text_that_is_there_once_and_names_tests_that_exist():
    script = _script()
    for m in script.MUTATIONS:
        assert (ROOT / m.path).read_text().count(m.old) == 1, m.name
        for test in m.tests:
            path, name = test.split("::")
            assert f"def {name}(" in (ROOT / path).read_text(), test
