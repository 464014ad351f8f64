"""``python -m msv_tools.consistency`` runs its seeds as a campaign on Dask workers (an embedded cluster of two
here): the table it prints is the one of the seed statistics of run_consistency's runs of the same seeds,
computed here one after the other without the engine."""

from __future__ import annotations

import pytest

from msv_tools import consistency

pytestmark = pytest.mark.integration
pytest.importorskip("distributed")


def test_cli_table_over_seeds_on_the_engine_equals_the_direct_runs(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["dp_lumped", "--seeds", "1-2", "--duration", "8", "--workers", "2", "--consistent"]
    assert consistency.main(argv) == 0
    out, err = capsys.readouterr()
    tuning = consistency.CONSISTENT_TUNING["dp_lumped"]
    runs = [consistency.run_consistency("dp_lumped", tuning, seed, 8.0) for seed in (1, 2)]
    expected = [*consistency.TABLE_HEADER, *(s.line() for s in consistency.seed_statistics(runs))]
    lines = out.splitlines()
    assert lines[0].startswith("dp_lumped msv_estimator.window=5.0 ") and lines[0].endswith("seeds 1-2, t > 5 s")
    assert lines[1:] == expected
    assert len(expected) == 2 + 5  # nees_pose, nees_velocity, nees_state, nees_ext, nis
    assert "msv-campaign: 2 runs in " in err and ": 2 ok, 0 failed" in err  # ran through the campaign engine
