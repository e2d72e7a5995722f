"""Predictors; importing this package registers every model it ships."""
from .base import Predictor, Transition, available_models, load_predictor, predictor_class, register  # noqa: F401
from . import fossen  # noqa: F401,E402  (registers "fossen")
from . import msmlp, seq2seq  # noqa: F401,E402  (registers "msmlp" and "seq2seq")
