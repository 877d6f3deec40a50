"""One LinkageSpec -> two plants: the in-house ERLS model and the Exudyn reference.

The bottom layer: ``model_builder <- controller <- hil <- twin <- validation <- twin.cli``.
It imports no ``socket``, ``time`` or ``argparse``.
"""
