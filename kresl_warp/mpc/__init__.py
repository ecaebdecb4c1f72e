"""MPC expert (paper Fig. 1): convex MPC on a single rigid body, solved with PIQP.

``stance_forces`` returns the MPC's ground reaction forces for a batch of robot states;
``a1_rigid_body`` gives the mass, inertia and CoM of our A1 model at the nominal stand.
"""

from kresl_warp.mpc.convex_mpc import ConvexMPCConfig, stance_forces
from kresl_warp.mpc.qp import PIQPSettings
from kresl_warp.mpc.rigid_body import RigidBody, a1_rigid_body

__all__ = ["ConvexMPCConfig", "PIQPSettings", "RigidBody", "a1_rigid_body", "stance_forces"]
