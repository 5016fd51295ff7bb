"""The field tables of ``layouts``: indices, dtypes, schemas and CSV lines agree."""

import numpy as np

from forcerl_cli.io.trace_schemas import SCHEMAS
from forcerl_cli.sim import layouts as lay


def test_constants_follow_the_tables():
    assert [lay.STEP_LOG.index(n) for n in ("episode", "action", "q_value", "dq2")] == [
        lay.L_EPISODE, lay.L_ACTION, lay.L_QVALUE, lay.L_DQ2]
    assert lay.RECORD.index("fx") == lay.R_FX and lay.RECORD.n == lay.N_REC
    assert lay.TRANSITIONS.index("done") == lay.T_DONE
    assert lay.EPISODE_OUT.index("epsilon") == lay.EO_EPSILON
    assert lay.EPISODES.names == lay.EPISODE_COLUMNS


def test_structured_view_types_each_column():
    rec = lay.RECORD.zeros(3)
    rec[:, lay.R_ACTION] = [4, -1, 36]
    rec[:, lay.R_IN_RECESS] = [0, 1, 1]
    s = lay.RECORD.structured(rec)
    assert s.dtype.names == lay.RECORD.names
    assert s["action"].tolist() == [4, -1, 36] and s["in_recess"].tolist() == [False, True, True]


def test_mcap_schemas_come_from_the_tables():
    sample = [f[0] for f in SCHEMAS["ArmSample"]]
    assert sample == ["run", *lay.RECORD.names]
    assert [f[0] for f in SCHEMAS["TrainEpisode"]] == list(lay.EPISODE_COLUMNS)
    assert dict((f[0], f[2]) for f in SCHEMAS["ArmSample"])["fx"].endswith("[N]")


def test_csv_line_reads_back_bit_for_bit():
    row = (7, 0.1 + 0.2, 1 / 3, 2 / 3, 0.5, 30, True)
    line = lay.EPISODES.csv_line(row)
    assert lay.EPISODES.csv_header.split(",") == list(lay.EPISODE_COLUMNS)
    back = np.array(line.split(","), dtype=float)
    np.testing.assert_array_equal(back, np.array(row, dtype=float))
