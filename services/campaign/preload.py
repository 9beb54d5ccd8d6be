"""Imported by the forkserver the local cluster's workers fork from: readies that process once
(:func:`~mpc_track.services.campaign.worker.prepare_worker`), so that every worker forked from
it starts with the simulator loaded instead of importing it again. Importing this module is
its whole purpose; nothing else imports it."""

from mpc_track.services.campaign.worker import prepare_worker

prepare_worker()
