"""One LinkageSpec -> two plants: the in-house ERLS model and the Exudyn reference.

Import direction: ``model_builder <- controller <- hil <- twin``, ``validation`` on top.
"""
