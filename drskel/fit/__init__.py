"""The SDF fit (Clémot & Digne 2023): its loss terms, the pretrained sphere and :func:`~drskel.fit.train.fit_field`.

``python -m drskel.fit`` is the command line (:mod:`drskel.cli.fit`).
"""
