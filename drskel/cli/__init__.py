"""Command lines: ``python -m drskel.fit``, ``drskel.skeleton``, ``drskel.glyphs``, ``drskel.morph``,
``drskel.template`` and ``drskel.batch``.

Each parses its arguments, sets up logging and the backend, runs the library functions and maps drskel's own
input errors to exit code 2; anything else is a bug and keeps its traceback.
"""
