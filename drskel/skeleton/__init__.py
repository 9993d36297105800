"""Skeleton extraction, stage by stage: surface samples -> candidates -> selection (set-cover MILP) -> meshing,
tied together by :func:`~drskel.skeleton.extract.extract_skeleton`.

``python -m drskel.skeleton`` is the command line (:mod:`drskel.cli.skeleton`).
"""
