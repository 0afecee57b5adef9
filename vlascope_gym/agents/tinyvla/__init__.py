"""TinyVLA: an OpenVLA-shaped model small enough for CI, registered with transformers.

Importing this package registers the config, model, image processor and processor with
``AutoConfig``, ``AutoModelForVision2Seq``, ``AutoImageProcessor`` and ``AutoProcessor``
under the model type ``"vlascope_tinyvla"``, so its checkpoints load without remote code.
"""

from transformers import AutoConfig, AutoImageProcessor, AutoModelForVision2Seq, AutoProcessor

from vlascope_gym.agents.tinyvla.builder import DEFAULT_NORM_STATS, DEFAULT_UNNORM_KEY, TinyVLA
from vlascope_gym.agents.tinyvla.configuration import MODEL_TYPE, TinyVLAConfig
from vlascope_gym.agents.tinyvla.modeling import TinyVLAForActionPrediction
from vlascope_gym.agents.tinyvla.processing import TinyVLAImageProcessor, TinyVLAProcessor

AutoConfig.register(MODEL_TYPE, TinyVLAConfig, exist_ok=True)
AutoModelForVision2Seq.register(TinyVLAConfig, TinyVLAForActionPrediction, exist_ok=True)
AutoImageProcessor.register(TinyVLAConfig, TinyVLAImageProcessor, exist_ok=True)
AutoProcessor.register(TinyVLAConfig, TinyVLAProcessor, exist_ok=True)

__all__ = [
    "DEFAULT_NORM_STATS",
    "DEFAULT_UNNORM_KEY",
    "MODEL_TYPE",
    "TinyVLA",
    "TinyVLAConfig",
    "TinyVLAForActionPrediction",
    "TinyVLAImageProcessor",
    "TinyVLAProcessor",
]
