"""Predictors; importing this package registers every model it ships."""
from .registry import (ModelInfo, available_models, competitor_models, is_reference, model_info,  # noqa: F401
                       network_models, predictor_class, reference_models, register)
from .base import Predictor, Transition, load_predictor  # noqa: F401
from . import fossen  # noqa: F401,E402  (registers "fossen")
from . import msmlp, seq2seq, gru  # noqa: F401,E402  (registers "msmlp", "seq2seq" and "gru")
from . import truth  # noqa: F401,E402  (registers the plant's own equations, a reference)
from .truth import ModelUnavailable, equations_for_plant  # noqa: F401,E402
