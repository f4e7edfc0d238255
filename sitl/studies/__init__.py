"""The study's parametric experiments E1-E4 and the metric landscape (docs/model.md §9).

Each module exposes one function returning ``{"rows": [...]}`` (the JSON the CLI prints)
and writing its PNG figures under an output folder; ``encounter.py`` holds what they
share (the single-encounter geometry, the study configs, the table printer).
"""
