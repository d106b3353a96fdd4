"""Character jobs: content-hash cache, local (joblib/loky) and Dask execution, crowd variety, builds.

Public surface::

    from crowdgen.jobs import build, BuildOptions, run_jobs, ResultCache, JobSpec
    summary = build(load_recipe("recipes/office.toml"), "out/office", BuildOptions(n_jobs=2))
    summary.exit_code      # 0 when every character was built
"""
from crowdgen.jobs.build import BuildOptions, BuildSummary, build
from crowdgen.jobs.cache import ResultCache, default_cache_dir
from crowdgen.jobs.runner import RunReport, run_jobs
from crowdgen.jobs.spec import CharacterResult, Failure, JobSpec, job_key, synthesis_job

__all__ = ["BuildOptions", "BuildSummary", "CharacterResult", "Failure", "JobSpec", "ResultCache", "RunReport",
           "build", "default_cache_dir", "job_key", "run_jobs", "synthesis_job"]
