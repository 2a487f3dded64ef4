"""The GTSAM plugin: factors, measurement model, kernels, geometry, cameras, batched
linearisation, optimizer and SLAM helpers. Imports gtsam, numpy and pycolmap only."""
