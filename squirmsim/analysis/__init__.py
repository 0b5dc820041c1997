"""Statistics and figures from squirmsim trajectory files (H5MD), nothing else.

Modules, one idea each:

- read: `TrajectoryFile`, the H5MD layout (unwrapped = position + image * box), lags -> frames
- scene: `SeedPool`, several files (seeds) of one scene, tracer blocks for errors
- displacements: streaming over x(t+k) - x(t) in frame windows; moments, histograms
- blocks: delete-one-block jackknife
- pdf: displacement PDFs (pooled x, y, z, a film's x, y, and origins), rescaled PDFs
- tails: power-law tail exponent; Gaussian + exponential mixture (Leptos et al. 2009)
- msd: FFT mean-squared displacement (tracers in batches), local slope
- diffusion: fit <Δx²> = 2 D_eff Δt [1 - exp(-Δt/τ)]
- kurtosis: excess kurtosis against lag, Gaussianity time
- pair: squirmer–tracer g(r, θ) in the swimmer frame
- polar: polar order |Σp|/N_p
- sweep: D_eff against φ_v and the dilute law D_eff - D0 = α φ_v
- reference: published values (squirmsim/data/reference.json)
- figures, report, progress, optimize: plotting, CSV/summary.json, progress line, numerics
- tasks: each analysis as one call (compute, write, summarise); cli: the click group
- vacf: velocity autocorrelation, discrete Green–Kubo; transport: drift per run, D(Δt),
  MSD line fit in a window; rescaled: rescaled PDFs and their distance to the unit Gaussian;
  transport_tasks, transport_figures, transport_cli, cliopts: their tables, figures, commands

Only numpy, h5py, matplotlib and click are used (no scipy).
"""
