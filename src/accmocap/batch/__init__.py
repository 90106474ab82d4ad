"""Batch processing of many recordings on a Dask cluster, and synthetic studies to test it on.

``discover_jobs`` (folder or manifest) -> ``run_batch`` (one Dask task per recording, each the
same ``capture_files`` as ``accmocap capture``; failures isolated; finished recordings skipped on
restart) -> the summary table (CSV + Parquet).  ``simulate_study`` writes N recordings with truth
and a manifest.  See ``docs/batch.md``.
"""

from .engine import BatchError, BatchResult, SchedulerError, dask_client, default_workers, run_batch
from .jobs import MANIFEST_COLUMNS, Job, discover_jobs, jobs_from_folder, jobs_from_manifest
from .study import simulate_study
from .summary import read_summary_parquet, summary_columns, write_summary
from .worker import MARKER_NAME, is_complete, job_fingerprint, process_job

__all__ = ["BatchError", "BatchResult", "SchedulerError", "dask_client", "default_workers", "run_batch", "MANIFEST_COLUMNS",
           "Job", "discover_jobs", "jobs_from_folder", "jobs_from_manifest", "simulate_study",
           "read_summary_parquet", "summary_columns", "write_summary", "MARKER_NAME", "is_complete",
           "job_fingerprint", "process_job"]
