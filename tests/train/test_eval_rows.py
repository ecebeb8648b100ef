"""`gdn eval`'s rows named after the service's sampler sample with its one definition
(`gdn_inference.sampling.service_sampler`, `service_guidance`): no dataset, no model."""

from __future__ import annotations

from pathlib import Path

from gdn_inference.sampling import SamplerSettings, service_guidance, service_sampler
from gdn_train.evaluate import GROUND_TRUTH, headline_methods, paper_methods, service_methods

SERVICE_ROW = "GDN DDIM(10) η=1 α=0.5 + guidance K=3 M=2"


def test_the_service_row_is_the_services_default_sampler():
    ground_truth, service = service_methods(Path("model"))
    assert ground_truth.name == GROUND_TRUTH
    assert service.name == SERVICE_ROW
    assert service.settings == service_sampler("gdn", guidance=service_guidance())


def test_the_guided_ddim_rows_use_the_services_guidance():
    rows = {m.name: m.settings for m in paper_methods(Path("model"))}
    assert rows["GDN DDIM(10) + guidance K=3 M=2"] == SamplerSettings(
        "ddim", guidance=service_guidance()
    )
    assert rows["GDN DDIM(10) η=1 α=1 + guidance K=3 M=2"].guidance == service_guidance()
    headline = [m.name for m in headline_methods(Path("model"))]
    assert SERVICE_ROW in headline and "GDN DDIM(10) + guidance K=3 M=2" in headline
