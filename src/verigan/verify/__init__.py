"""General verification of ONNX networks against VNN-LIB properties (VNN-COMP's format)."""
