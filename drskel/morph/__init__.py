"""Volume-preserving neural shape morphing (Buonomo, Digne & Chaine, SGP 2025) on drskel's neural core.

Given two shapes S0 and S1 as signed distances g0 and g1 (any drskel field), a space-time SIREN f(x, t) whose
level sets S_t = {f(., t) = 0} go from S0 at t = 0 to S1 at t = 1, moved by a velocity V through the
level-set equation d_t f + <grad f, V> = 0. With V divergence-free on the zero level set (``adaptive``:
V = curl D + beta(f) grad u) the enclosed volume is kept.

``model`` (the networks, their jets, :class:`~drskel.morph.model.MorphField`), ``losses`` (pure terms),
``config`` (:class:`~drskel.morph.config.MorphConfig`), ``shapes`` (targets: exact SDFs, fitted fields,
volume matching), ``fit`` (the warm start and the morph on :func:`drskel.nn.loop.run_adam`), ``outputs``
(frames, volumes, particles, skeletons, renders) and ``api`` (:func:`~drskel.morph.api.morph`).
"""
