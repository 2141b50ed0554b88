"""What runs on any robot, simulated or real, and imports no MuJoCo: the `Robot` interface, the one
control loop, the policy adapter, the perceived scene and the V2F handover (docs/v2f.md)."""
