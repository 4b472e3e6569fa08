"""Layer 4: the dense neural SLAM system (NICE-SLAM core and the EvenNICER event loss)."""
