"""Physics: the humanoid under PD control imitating a reference (paper Sec. 3, Eq. 1-7)."""
