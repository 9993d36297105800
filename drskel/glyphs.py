"""``python -m drskel.glyphs FONT CHARS --out DIR`` (see :mod:`drskel.cli.glyphs`)."""

if __name__ == "__main__":
    import sys

    from drskel.cli.glyphs import main

    sys.exit(main())
