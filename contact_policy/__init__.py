"""contact_policy: ForceFlow, the force-conditioned flow-matching policy of the interaction stage."""
