"""Monte Carlo campaigns on the core loop (``ftcekf campaign``); see docs/campaigns.md.

* :mod:`cosim.campaign.spec`: the TOML spec, its grid x random expansion, one run's parameters;
* :mod:`cosim.campaign.runner`: execution (local processes or Dask), per-run metrics, streaming, resume,
  the FMU cross-check;
* :mod:`cosim.campaign.stats`: statistics on the run table;
* :mod:`cosim.campaign.report`: report.md and figures.
"""
from cosim.campaign.spec import CampaignSpec, RunParams, RunSpec, SpecError, load_spec, parse_spec

__all__ = ["CampaignSpec", "RunParams", "RunSpec", "SpecError", "load_spec", "parse_spec"]
