"""Grasp detection (Sections V-VI): an SSD on VGG16 that classifies grasp angles, its loss, training,
inference and evaluation with the rectangle metric."""
from .box_utils import angle_to_label, decode, encode, grasps_to_targets, jaccard, label_to_angle, match, nms
from .loss import MultiBoxLoss
from .model import CPU, PAPER, PRESETS, DetectorConfig, GraspSSD, build_detector, load_vgg16_weights

__all__ = [
    "angle_to_label", "label_to_angle", "encode", "decode", "match", "jaccard", "nms", "grasps_to_targets",
    "MultiBoxLoss", "DetectorConfig", "PAPER", "CPU", "PRESETS", "GraspSSD", "build_detector",
    "load_vgg16_weights",
]
