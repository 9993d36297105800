"""A learned template shape warped by a neural ODE, with the Killing-energy flow regulariser.

A set of shapes is encoded as one template implicit f_θ and, per shape, a latent code z_i whose flow
(a velocity network v_θ(x, t, z) integrated by an unrolled RK4) carries the shape onto the template [NDF];
the Killing energy of the flow keeps the warp near-rigid, so that the template keeps the shapes' structure
[DSB]. Modules: :mod:`~drskel.template.model` (the networks, the ODE, the Killing energy),
:mod:`~drskel.template.losses`, :mod:`~drskel.template.config`, :mod:`~drskel.template.shapes` (the data),
:mod:`~drskel.template.objective` (the loss of a step, the point pools, the code-only encoding),
:mod:`~drskel.template.fit` (the fit on :func:`drskel.nn.loop.run_adam`), :mod:`~drskel.template.result`
(decode, warp, encode, files), :mod:`~drskel.template.metrics`, :mod:`~drskel.template.outputs` (the figures and
files of a run) and :mod:`~drskel.template.pipeline` (:func:`~drskel.template.pipeline.learn`, what
``python -m drskel.template`` runs).

  [DSB] Dummer, Strisciuglio & Brune, "Structure preserving implicit shape encoding via flow regularization",
        GeoMedIA 2022.
  [NDF] Sun et al., "Topology-preserving shape reconstruction and registration via neural diffeomorphic
        flow", CVPR 2022.
"""
