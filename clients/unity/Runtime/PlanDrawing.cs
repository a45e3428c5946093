// What a plan draws at runtime (in a build and in a headset, where Gizmos never show): the band
// from the hand to its anchor, and the stiffness ellipsoid at the hand as a scaled sphere mesh.
// Plain C# (no UnityEngine), so the same numbers are tested outside Unity; PlanVisuals.cs puts
// them on a LineRenderer and a sphere.
using System;

namespace Exoserve
{
    /// <summary>The runtime drawing of the plan a command follows: whether the band is fresh, and
    /// the ellipsoid's rotation and scale in the robot base's frame (the service's "unity" frame).
    /// Call Update once per frame with the command's kind and PlanSession.CommandPlan; the
    /// ellipsoid is worked out again only when the plan changes.</summary>
    public sealed class PlanDrawing
    {
        /// <summary>The diameter of the sphere mesh the ellipsoid scales [mesh units]: Unity's
        /// built-in sphere (GameObject.CreatePrimitive) has radius 0.5, so a scale s gives a
        /// semi-axis s / 2.</summary>
        public const double SphereMeshDiameter = 1.0;

        /// <summary>The command follows a fresh plan as it is (CommandKind.Plan): the band is drawn
        /// in its fresh colour; otherwise (Ramp, Hold, Safe) in the warning colour.</summary>
        public bool BandFresh { get; private set; }

        /// <summary>An ellipsoid is to be shown: the command follows a plan (not Safe) that has a
        /// Cartesian stiffness with every principal stiffness positive.</summary>
        public bool EllipsoidVisible { get; private set; }

        /// <summary>The ellipsoid's rotation (x, y, z, w) in the robot base's frame: local x, y, z
        /// onto the principal axes, softest first.</summary>
        public readonly double[] Rotation = { 0, 0, 0, 1 };

        /// <summary>The semi-axes [m]: the softest is the size given to Update, the others
        /// size * sqrt(k_min / k_i) (the energy ellipsoid: a soft direction is long).</summary>
        public readonly double[] SemiAxes = new double[3];

        /// <summary>The sphere mesh's local scale: 2 * SemiAxes / SphereMeshDiameter per axis.</summary>
        public readonly double[] Scale = new double[3];

        /// <summary>Principal stiffnesses of the drawn plan [N/m], ascending.</summary>
        public readonly double[] Stiffness = new double[3];

        /// <summary>The plan drawn (the last one given to Update with a stiffness), or null.</summary>
        public PlanResponse Drawn { get; private set; }

        /// <summary>How many times the ellipsoid was worked out (once per new plan).</summary>
        public int Computed { get; private set; }

        double size = double.NaN;
        bool valid;

        /// <summary>The drawing for <paramref name="command"/> following <paramref name="plan"/>
        /// (PlanSession.CommandPlan; null when Safe), the softest semi-axis
        /// <paramref name="size"/> [m] long.</summary>
        public void Update(CommandKind command, PlanResponse plan, double size)
        {
            BandFresh = command == CommandKind.Plan;
            if (plan != null && (!ReferenceEquals(plan, Drawn) || size != this.size))
            {
                Drawn = plan;
                this.size = size;
                valid = Compute(plan, size);
                Computed++;
            }
            EllipsoidVisible = command != CommandKind.Safe && plan != null && valid;
        }

        bool Compute(PlanResponse plan, double size)
        {
            var k = plan.CartesianStiffness;
            if (k == null || k.Length != 3 || !(size > 0) || double.IsInfinity(size)) return false;
            for (int i = 0; i < 3; i++)
            {
                if (k[i] == null || k[i].Length != 3) return false;
                for (int j = 0; j < 3; j++)
                    if (double.IsNaN(k[i][j]) || double.IsInfinity(k[i][j])) return false;
            }
            var e = Ellipsoid.FromStiffness(k);
            var s = Ellipsoid.SemiAxes(e, size);
            if (s == null) return false;  // an unstable pose: no ellipsoid
            var q = Ellipsoid.Quaternion(e.Axes);
            Array.Copy(q, Rotation, 4);
            for (int i = 0; i < 3; i++)
            {
                SemiAxes[i] = s[i];
                Scale[i] = 2 * s[i] / SphereMeshDiameter;
                Stiffness[i] = e.Stiffness[i];
            }
            return true;
        }
    }
}
