"""Data that ships with mjnav, installed as the package ``mjnav.assets`` and read with
:mod:`importlib.resources`: the paper's map set (``maps/``, CC BY 4.0, see
``maps/ATTRIBUTION.md``), the wall textures (``textures/``), the suite's presets (``presets/``)
and the paper's result tables (``paper_results.json``).

It lives at the top of the repository, beside the code, so that the data is not mistaken for
code; ``pyproject.toml`` maps the folder to ``mjnav.assets``.
"""
