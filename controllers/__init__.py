"""Reference policies: the paper's admittance virtual-sphere controller and the Policy protocol."""
