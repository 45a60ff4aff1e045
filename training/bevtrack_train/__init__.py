"""Training of bevtrack's learned tracker: the double Siamese network of "Efficient Bird Eye View
Proposals for 3D Siamese Tracking" (BMVC 2019) — BEV Siamese RPN proposals and a 3D Siamese
PointNet with shape completion — trained on KITTI-format data and exported to ONNX.

numpy-only modules: config, geometry, kitti, bev, anchors, shapes, samples, synthetic.
torch modules: model, losses, train, export.
"""

__version__ = "0.1.0"
