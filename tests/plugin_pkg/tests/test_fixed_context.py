"""The example plugin's own tests, as a third party writes them: sprl's test kit checks the
whole curriculum contract (samples, update, snapshot, state round trip) in one call."""

from __future__ import annotations

from sprl_example_plugin import FixedContext

from sprlcli.testing import check_curriculum, make_curriculum_context


def test_fixed_context_meets_the_curriculum_contract():
    check_curriculum(FixedContext)  # with its Params defaults
    check_curriculum(FixedContext, {"context": [9.0, 9.0]})  # outside the box: clipped


def test_fixed_context_samples_its_context():
    ctx = make_curriculum_context(space=([0.0, 0.0], [4.0, 4.0]))
    cur = FixedContext(FixedContext.Params(context=[1.0, 2.0]), ctx)
    assert cur.sample(3).tolist() == [[1.0, 2.0]] * 3
