"""Monte Carlo robustness study (``clmr robustness``): spec, draws, serial/Dask execution, report."""
