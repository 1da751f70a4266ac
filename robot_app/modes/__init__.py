"""The commands a person types, one module each: parse -> check -> call the layers below.

Modes import from the lower layers (``ds``, ``robot``, ``sim``, ``io``, ``report``, the
shared `robot_app.board_model`); no lower layer imports a mode.
"""
