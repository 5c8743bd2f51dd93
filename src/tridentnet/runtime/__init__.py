"""Running a trained model outside training: export (ONNX, TorchScript) and fast inference."""
