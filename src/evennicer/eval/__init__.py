"""Layer 5: metrics (ATE, mesh, depth L1, PSNR/SSIM), reports and plots over run directories."""
