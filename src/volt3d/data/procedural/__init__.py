"""A procedural ShapeNet: 13 part-based families rendered and voxelised in the exact R2N2 format.

``shapes`` (families, normalisation) builds objects from ``primitives`` (analytic parts with a mesh
and an inside test) coloured by ``materials``; ``render`` draws the 24 views, ``voxelize`` the 32³
grid, and ``generate.generate_dataset`` writes ShapeNetRendering/, ShapeNetVox32/ and ShapeNet.json.

Two generator versions (``generate.GeneratorConfig``; docs/generator.md): v1 writes the bytes of the
37,154-object large set; v2, the default, widens the grammars (``shapes_*_v2``) and textures the parts
(``materials.dress``, ``textures``), each half switchable on its own.
"""
