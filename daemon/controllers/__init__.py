"""Every controller the loop can switch to (`base`: zero torque, damping, the PD hold and posture
sequence; `learned`: the hierarchical learner), and the registry of their names (`registry`)."""
