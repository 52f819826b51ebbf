"""The physics: positions and energies, the heading-frame mass matrix, generalised forces, mode shapes, modal integrals, sensors, and the parameters with their constraints."""
