// Unity types for the contract's arrays. The service's "unity" frame is Unity's own axes
// (x right, y up, z forward) relative to the robot base, so vectors map component by component;
// convert to world space with the robot base Transform (TransformPoint, localToWorldMatrix).
#if UNITY_5_3_OR_NEWER
using UnityEngine;

namespace Exoserve
{
    public static class UnityExtensions
    {
        public static double[] ToArray(this Vector3 v) { return new double[] { v.x, v.y, v.z }; }

        /// <summary>Write v into an existing 3-array (no allocation per frame).</summary>
        public static void CopyTo(this Vector3 v, double[] a)
        {
            a[0] = v.x;
            a[1] = v.y;
            a[2] = v.z;
        }

        public static Vector3 ToVector3(this double[] a) { return new Vector3((float)a[0], (float)a[1], (float)a[2]); }

        /// <summary>Row i of a 3x3 answer matrix (e.g. cartesian_stiffness) as a Vector3.</summary>
        public static Vector3 Row(this double[][] m, int i) { return m[i].ToVector3(); }

        /// <summary>A 3x3 answer matrix (N/m, m/N, ...) in the upper-left of a Matrix4x4, 1 in the
        /// corner: e.g. stiffness.ToMatrix4x4().MultiplyVector(displacement) is the restoring
        /// force's magnitude and direction (sign: F = -K d).</summary>
        public static Matrix4x4 ToMatrix4x4(this double[][] m)
        {
            var r = Matrix4x4.identity;
            for (int i = 0; i < 3; i++)
                for (int j = 0; j < 3; j++)
                    r[i, j] = (float)m[i][j];
            return r;
        }

        /// <summary>The hand position [m] of a kinematics or plan answer.</summary>
        public static Vector3 PositionVector(this KinematicsResponse k) { return k.Position.ToVector3(); }

        /// <summary>The rotation taking local x, y, z onto the ellipsoid's axes 0, 1, 2 (a proper
        /// rotation: the service and Ellipsoid.FromStiffness give det +1 bases).</summary>
        public static Quaternion Rotation(this EllipsoidOut e)
        {
            var q = Exoserve.Ellipsoid.Quaternion(e.Axes);
            return new Quaternion((float)q[0], (float)q[1], (float)q[2], (float)q[3]);
        }

        /// <summary>For Gizmos.matrix: a unit sphere drawn under it is the energy ellipsoid at
        /// <paramref name="centre"/>, its softest semi-axis <paramref name="size"/> [m] long. False
        /// (and identity) when a stiffness is not positive (an unstable pose).</summary>
        public static bool TryEllipsoidMatrix(this EllipsoidOut e, Vector3 centre, float size, out Matrix4x4 matrix)
        {
            var s = Exoserve.Ellipsoid.SemiAxes(e, size);
            if (s == null)
            {
                matrix = Matrix4x4.identity;
                return false;
            }
            matrix = Matrix4x4.TRS(centre, e.Rotation(), new Vector3((float)s[0], (float)s[1], (float)s[2]));
            return true;
        }

        public static BandTarget Band(Vector3 anchor, double stiffness)
        {
            return new BandTarget { Anchor = anchor.ToArray(), Stiffness = stiffness };
        }
    }
}
#endif
