"""Drone / bird recognition: alpha-shape features, PointNet without T-Net, kNN/SVM/RF baselines.

`Classifier.load()` gives the network with the weights shipped in ``weights/``;
`Classifier.predict(samples)` labels the `ClusterSamples` built by
`liswarm.stages.accumulate.Accumulator`. Torch loads when a classifier is first used.
"""

from __future__ import annotations

from liswarm.recognition.classifier import CLASSES, Classifier
from liswarm.recognition.samples import ClusterSamples, pad_point_sets

__all__ = ["CLASSES", "Classifier", "ClusterSamples", "pad_point_sets"]
