"""GDN training: PyTorch twins of the core math, the network, training and ONNX export."""
