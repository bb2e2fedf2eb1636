"""Neural networks of UniPi: the video U-Net (planner and temporal super-resolution),
the text-conditioned video model around it, and the inverse-dynamics model."""
from unipi_jax.models.configs import (IDM_CONFIGS, UNET_CONFIGS, IDMConfig, UNetConfig,
                                      get_idm_config, get_unet_config)
from unipi_jax.models.conditioning import (condition_channels, frame_context,
                                           upsample_lowres, validate_inputs)
from unipi_jax.models.frames import to_float, to_uint8
from unipi_jax.models.idm import InverseDynamics, contact_on, frame_pairs, init_idm
from unipi_jax.models.random_params import random_params
from unipi_jax.models.unet3d import UNet3D, count_params, dummy_inputs, init_unet, param_count
from unipi_jax.models.video_model import ConditionalVideoModel

__all__ = [
    "IDM_CONFIGS", "UNET_CONFIGS", "IDMConfig", "UNetConfig", "get_idm_config",
    "get_unet_config", "condition_channels", "frame_context", "upsample_lowres",
    "validate_inputs", "InverseDynamics", "contact_on", "frame_pairs", "init_idm",
    "random_params", "UNet3D", "count_params", "dummy_inputs", "init_unet", "param_count",
    "ConditionalVideoModel", "to_float", "to_uint8",
]
