"""Predictors; importing this package registers every model it ships."""
from .registry import ModelInfo, available_models, model_info, network_models, predictor_class, register  # noqa: F401
from .base import Predictor, Transition, load_predictor  # noqa: F401
from . import fossen  # noqa: F401,E402  (registers "fossen")
from . import msmlp, seq2seq, gru  # noqa: F401,E402  (registers "msmlp", "seq2seq" and "gru")
