"""``simify view DIR``: any output folder of simify in a 3D viewer in the browser.

A folder of ``simify real2sim`` (the captured points over each completed mesh), of
``simify optimize`` (the best arrangement, the placement order, the rewards per generation, the
validated candidates), of ``simify execute`` (the arm and the objects over time, the looks, the
stage where each object stopped) or of ``simify run`` (all of them in one recording) is read
(:mod:`simify.view.folders` and the ``*_reader`` modules), logged to a rerun recording
(:mod:`simify.view.record` through :class:`simify.view.recorder.Recorder`) and served on
127.0.0.1 by rerun's web viewer (:mod:`simify.view.server`).

rerun-sdk is an optional extra (``pip install "simify[view]"``); only
:mod:`simify.view.canvas` imports it, when a recording is made. Nothing outside this package
imports it.
"""
