# Dask settings for workers of an existing cluster that runs uasim sweeps:
#   DASK_CONFIG=examples/dask dask worker tcp://scheduler:8786 --nthreads 1 --preload uasim.sweep._worker
# Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536 (glibc returns freed memory to the
# system at once); flights free and allocate arrays all the time and ran 14-22% slower that way.
# uasim's own LocalCluster does the same as this file.
distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
      OMP_NUM_THREADS: 1
      OPENBLAS_NUM_THREADS: 1
      MKL_NUM_THREADS: 1
      NUMBA_NUM_THREADS: 1
      UASIM_NUM_THREADS: 1
