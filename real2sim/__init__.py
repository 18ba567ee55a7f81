"""One RGB-D view (or several) of a table -> a simulation-ready ``simify-scene/1`` directory.

Stages, each a registry of backends: :mod:`real2sim.segmentation`, :mod:`real2sim.completion`,
registration (:mod:`real2sim.refine`, :mod:`real2sim.registration`), :mod:`real2sim.physics`,
:mod:`real2sim.export`; :func:`real2sim.pipeline.run_real2sim` runs them (``simify real2sim``).
:mod:`real2sim.metrics` scores reconstructions the paper's way, and :mod:`real2sim.rgbd_renderer`
renders ground-truth RGB-D on a CPU for tests and benchmarks. Imports only the scene-format side
of ``simify_gym``.
"""
