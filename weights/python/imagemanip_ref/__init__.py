"""Reference side of imagemanip-v1: the training-time PyTorch model (what users train
elsewhere) and its export to the runtime's safetensors format. The ONNX Runtime
oracle joins here with issue 3 (b)."""
