"""Input and output: point clouds and meshes, 2D outlines (images, glyphs), PLY/OBJ/JSON files, atomic writes."""
