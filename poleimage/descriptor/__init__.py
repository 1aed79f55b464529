"""The Pole-Image, the handcrafted LiDAR-Iris baseline and the learned IrisEncoder."""
