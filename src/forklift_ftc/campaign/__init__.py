"""Monte Carlo robustness campaigns over faults, loads, speeds and noise.

- :func:`load_campaign_spec` / :func:`campaign_from_dict`: the validated :class:`CampaignSpec`
- :func:`run_campaign`: run or resume a campaign into a directory (local or Dask)
- :func:`load_results`: the per-run rows as a DataFrame
- :func:`summarise`: rates with Wilson intervals, distributions, ROC, controller comparison
- :func:`write_report`: a self-contained HTML report with embedded figures
"""

from .report import write_report
from .runner import draw_run, prepare_run, run_campaign, run_chunk
from .spec import (
           CampaignSpec,
           campaign_from_dict,
           campaign_from_toml,
           load_campaign_spec,
)
from .stats import Rate, median_ci, rate, summarise, wilson_interval
from .store import CampaignStore, load_results

__all__ = ["CampaignSpec", "load_campaign_spec", "campaign_from_dict", "campaign_from_toml", "run_campaign",
           "run_chunk", "draw_run", "prepare_run", "CampaignStore", "load_results", "summarise", "wilson_interval",
           "rate", "Rate", "median_ci", "write_report"]
