"""PPO (Schulman et al. 2017) as the paper uses it: Gaussian policy with fixed covariance, GAE, z-filter."""
