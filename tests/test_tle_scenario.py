"""scenario.source: tle places the agent at a real GEO slot with real neighbours."""

import numpy as np
import pytest

from satavoid.astro.tle import geo_mask, read_tle
from satavoid.env.core import no_action_collides
from satavoid.scenario.generator import ScenarioGenerator
from satavoid.scenario.tle_source import GeoCatalog
from tests.conftest import SNAPSHOT_DIR, make_params

pytestmark = pytest.mark.skipif(not (SNAPSHOT_DIR / "active.tle").exists(),
                                reason="CelesTrak snapshot not available")


def test_tle_source_blueprints():
    p = make_params({"scenario": {"source": "tle", "n_debris": [30, 40]}})
    res = read_tle(SNAPSHOT_DIR / "active.tle", "geo")
    recs = [r for r, m in zip(res.records, geo_mask(res.records)) if m]
    cat = GeoCatalog(recs, p.scenario.background_range_m)
    gen = ScenarioGenerator(p, tle_catalog=cat)
    bps = [gen.draw(5, i) for i in range(8)]
    assert all(bp.source == "tle" for bp in bps)
    r = np.array([np.linalg.norm(bp.agent_r_m) for bp in bps])
    assert np.all(np.abs(r - 42_164e3) < 100e3)  # a real GEO slot
    real = [int((bp.debris_norad > 0).sum()) for bp in bps]
    assert sum(real) > 0  # some real neighbours inside the background range
    for bp in bps:
        real_r = bp.debris_r_m[bp.debris_norad > 0]
        d = np.linalg.norm(real_r - bp.agent_r_m, axis=1)
        assert np.all((d >= 5e3) & (d <= 200e3))
        assert bp.n_debris <= 40
    assert no_action_collides(p, bps).all()  # threats are still injected
    again = ScenarioGenerator(p, tle_catalog=cat).draw(5, 3)
    assert again.equals(bps[3])
