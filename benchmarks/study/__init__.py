"""What accuracy costs in time: fitted HDAO error against ray-traced AO per quality level, next to
the forward time per 1920x1080 frame, and the ground truth's own noise and cost against spp.

``python -m benchmarks.study`` (``make study``) writes ``docs/accuracy_vs_time.json`` (every
number), ``docs/accuracy_vs_time.md`` (tables) and ``docs/accuracy_vs_time.png`` (error against
milliseconds; ground-truth noise and render time against spp). ``--tiny`` runs a seconds-scale
configuration (one scene, two quality levels, 32x32) that the test suite uses.

Three measurements, each independent of the others:

- fits: every scene x quality level (x with and without the normals path, on scenes that declare
  normals) is fitted with :func:`fit.solve.fit` exactly as ``hdao-fit`` does (kernel-scale
  candidates from the projected AO radius, a hard-mode scan, several Levenberg-Marquardt starts
  under a temperature continuation, a hard-mode polish), and scored in hard mode: MSE and SSIM
  (:func:`fit.report.metrics`) over the valid, unmasked pixels; beside it the grid baseline
  (:func:`fit.baseline.grid_search`) at the same kernel scale, so a level where both rise is the
  operator's and one where only the fit does is the optimiser's.
- frame time: the JAX ``jit`` forward (hard and soft) of one 1920x1080 frame per quality level and
  effect combination, on the study's own rendered buffers upsampled (nearest) to 1920x1080. The
  op has no data-dependent control flow, so the time depends on the size, quality and effects
  only; each row of the fit table takes the time of its own effects. The median of ``repeats``
  runs after one compile-and-warm-up call; the runs go in rounds over every case, so a burst of
  load from other processes falls on all cases alike.
- ground truth: one scene at a small resolution rendered at every spp of ``--noise-spp``, and once
  at a reference spp (4x the largest, another seed); the RMS AO difference to the reference and
  ``sqrt(mean AO.var)`` (the estimator's own standard error) over valid pixels, and Mitsuba's
  render seconds (including scene set-up).

Ground truth is cached under ``<cache>/study-...`` (one folder per resolution, spp and seed, since
a cache folder holds one render per scene view); a warm cache skips every render and reports the
render seconds recorded when it was made.

The package, one module a role: ``_config`` (presets, options, cache folders), ``_groundtruth``
(fit targets, the noise curve), ``_timing`` (frame time), ``_fits``, ``_summary``, ``_markdown``,
``_plot``, ``_run`` (the study in order, the files) and ``_cli``.
"""

from __future__ import annotations

from ._cli import main
from ._config import FULL, OUT_NAMES, SCHEMA, TINY, cache_dir, resolve_config
from ._fits import effect_key, fit_variants, run_fits
from ._groundtruth import load_scene_targets, noise_curve
from ._markdown import fmt, markdown
from ._plot import plot
from ._run import run_study, write_outputs
from ._summary import attach_times, summarise, tradeoff_sentence
from ._timing import call_seconds, frame_buffers, frame_fn, frame_times, median_ms, upsample_nearest

__all__ = [
    "FULL",
    "OUT_NAMES",
    "SCHEMA",
    "TINY",
    "attach_times",
    "cache_dir",
    "call_seconds",
    "effect_key",
    "fit_variants",
    "fmt",
    "frame_buffers",
    "frame_fn",
    "frame_times",
    "load_scene_targets",
    "main",
    "markdown",
    "median_ms",
    "noise_curve",
    "plot",
    "resolve_config",
    "run_fits",
    "run_study",
    "summarise",
    "tradeoff_sentence",
    "upsample_nearest",
    "write_outputs",
]
