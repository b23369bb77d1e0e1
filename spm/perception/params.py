"""Parameters of the generic stereo perception (pydantic only: importing them loads no OpenCV)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from spm.model.workflow import StrictModel


class DisparityParams(StrictModel):
    """StereoSGBM settings; defaults measured on Middlebury Cones (bench/perception.py)."""

    min_disparity: int = 0
    num_disparities: int = Field(default=64, ge=16)
    """Search range in pixels; a multiple of 16."""
    block_size: int = Field(default=5, ge=1, le=21)
    p1: int = 8
    """Smoothness penalty for disparity changes of 1 px, times block_size^2."""
    p2: int = 32
    """Smoothness penalty for larger changes, times block_size^2."""
    uniqueness_ratio: int = Field(default=10, ge=0, le=100)
    speckle_window: int = Field(default=100, ge=0)
    speckle_range: int = Field(default=2, ge=0)
    pre_filter_cap: int = 63
    mode: Literal["sgbm", "sgbm_3way", "hh", "hh4"] = "sgbm_3way"
    """sgbm_3way measured about 2x faster than sgbm here at equal accuracy."""
    pad_left: bool = True
    """Pad the pair on the left by num_disparities so the left strip gets matched."""
    lr_check: Literal["none", "warp", "full"] = "warp"
    lr_max_diff_px: float = Field(default=1.0, gt=0)

    @model_validator(mode="after")
    def _multiple_of_16(self) -> DisparityParams:
        if self.num_disparities % 16:
            raise ValueError(f"num_disparities must be a multiple of 16, got {self.num_disparities}")
        if self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd, got {self.block_size}")
        return self


class ConfidenceParams(StrictModel):
    texture_window_px: int = Field(default=9, ge=3)
    texture_ref: float = Field(default=6.0, gt=0)
    """Local grey-level standard deviation that counts as fully textured."""
    specular_value: int = Field(default=235, ge=0, le=255)
    """A pixel at least this bright (HSV value) ..."""
    specular_saturation: int = Field(default=60, ge=0, le=255)
    """... and at most this saturated is a specular highlight."""
    specular_dilate_px: int = Field(default=5, ge=0)
    min_valid_fraction: float = Field(default=0.5, ge=0, le=1)
    min_texture: float = Field(default=0.35, ge=0, le=1)
    max_specular_fraction: float = Field(default=0.25, ge=0, le=1)
    """Measured on the phantom band: tissue (diffuse white fat blotches) 16 %, liver-like specular 30-41 %."""


class StereoParams(StrictModel):
    disparity: DisparityParams = Field(default_factory=DisparityParams)
    confidence: ConfidenceParams = Field(default_factory=ConfidenceParams)
    min_confidence: float = Field(default=0.3, ge=0, le=1)


