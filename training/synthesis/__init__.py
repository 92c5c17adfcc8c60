"""Synthetic BOP datasets: a headless CPU rasteriser (moderngl on llvmpipe) and the `tinypose synth` command.

Modules: `renderer` (the GL renderer, also used for VSD depth), `objects` (YCB-V and user meshes, symmetries,
PLY and models_info), `appearance` (fixed procedural colours that respect each object's symmetry), `scene`
(random poses, lights, distractors, backgrounds), `writer` (the BOP files), `config` (typed settings and
presets), `generate` (the worker pool) and `command` (the CLI). Importing this package loads nothing heavy.
"""
