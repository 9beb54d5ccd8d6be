"""Monte Carlo campaigns: many simulations over scenario parameters, run on dask.distributed.

``spec`` (what to run: parameters, grid, random sample, seeds; :class:`CampaignError`),
``run`` (one run: the only caller of the simulator), ``store`` (the campaign directory:
one atomic JSON per run, ``results.parquet``), ``execute`` (the Dask part: local or remote
cluster, retries, resume), ``report`` (the plots), ``cli`` (``mpc-track campaign``).

Importing this package is cheap (argparse only); Dask, pandas and the simulator are imported
by the functions that need them.
"""

from mpc_track.services.campaign.cli import add_arguments, main
from mpc_track.services.campaign.spec import CampaignError, CampaignSpec, RunSpec

__all__ = ["CampaignError", "CampaignSpec", "RunSpec", "add_arguments", "main"]
