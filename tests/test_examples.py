"""Every class and function the package root exports has a numpydoc ``Examples`` section that runs.

The sections run as doctests with the rest of the suite (``--doctest-modules`` in pyproject.toml);
here: that none is missing, and that each holds at least one example to run.
"""

import doctest
import inspect

import accfb_mujoco


def exported():
    """The classes and functions of ``accfb_mujoco.__all__`` (constants such as PAPER are instances of EquationSet)."""
    objects = {name: getattr(accfb_mujoco, name) for name in accfb_mujoco.__all__}
    return {name: o for name, o in objects.items() if inspect.isclass(o) or inspect.isfunction(o)}


def test_every_export_has_an_examples_section():
    names = exported()
    assert len(names) >= 20  # the API: estimators, configurations, results, the system, the controller
    missing = [name for name, o in names.items() if "Examples\n    --------" not in (o.__doc__ or "")]
    assert missing == []


def test_every_examples_section_has_examples_to_run():
    finder = doctest.DocTestFinder(recurse=False)
    empty = []
    for name, o in exported().items():
        examples = [ex for test in finder.find(o, name) for ex in test.examples]
        if not examples:
            empty.append(name)
    assert empty == []
