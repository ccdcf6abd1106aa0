"""Foundation: rigid-body maps and tall-Jacobian linear algebra.

Batched log3/Jlog3, quaternions, RPY, SE(3) means, Kabsch; triangular factors and normal
equations of tall Jacobians without copies.
"""
