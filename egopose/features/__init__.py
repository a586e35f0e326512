"""Visual features of egocentric video: dense optical flow per frame and CNN features ψ (paper Sec. 3.1, 4.4).

``flow``  — :func:`~egopose.features.flow.compute_flow`, cached per take by :func:`~egopose.features.flow.flow_for_take`.
``cnn``   — the ResNet-18-style flow encoder, its pretext training and safetensors checkpoints.
``cache`` — :func:`~egopose.features.cache.features_for_take`: ψ (T, 128) per take, cached by a content key.
"""
