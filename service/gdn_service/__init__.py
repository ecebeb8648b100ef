"""The GDN inference service: FastAPI + onnxruntime + NumPy (no torch)."""
