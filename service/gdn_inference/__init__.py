"""GDN inference, torch-free: the exported ONNX model, DDPM/DDIM sampling with collision-cost
guidance, the table and collision filters, ranking, and `select_grasps`, the one pipeline that the
service and `gdn eval` both run."""
