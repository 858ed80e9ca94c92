"""The formation adaptation: r_k^alpha, r^alpha and k_d from the robots' repulsion (eqs. 19-21)."""
