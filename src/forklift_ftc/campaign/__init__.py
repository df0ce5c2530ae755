"""Monte Carlo robustness campaigns over faults, loads, speeds and noise.

- :func:`load_campaign_spec` / :func:`campaign_from_dict`: the validated :class:`CampaignSpec`
- :func:`run_campaign`: run or resume a campaign into a directory (local or Dask)
- :func:`load_results`: the per-run rows as a DataFrame
- :func:`summarise`: rates with Wilson intervals, distributions, ROC, controller comparison
- :func:`write_report`: a self-contained HTML report with embedded figures

Modules by job: ``spec`` (the frozen spec dataclasses and the file layout), ``distributions``,
``loader`` (TOML -> spec), ``draws`` (per-run draws, faults, noise), ``designs`` (plants and the
design caches), ``reduce`` (one metrics row per run), ``structure`` (the simd engine's fixed
structure), ``runner`` (chunks, campaigns, Dask), ``store``, ``stats``, ``report``, ``progress``.
"""

from .designs import prepare_run
from .draws import draw_run
from .loader import campaign_from_dict, campaign_from_toml, load_campaign_spec
from .report import write_report
from .runner import run_campaign, run_chunk
from .spec import CampaignSpec
from .stats import Rate, median_ci, rate, summarise, wilson_interval
from .store import CampaignStore, load_results

__all__ = ["CampaignSpec", "load_campaign_spec", "campaign_from_dict", "campaign_from_toml", "run_campaign",
           "run_chunk", "draw_run", "prepare_run", "CampaignStore", "load_results", "summarise", "wilson_interval",
           "rate", "Rate", "median_ci", "write_report"]
