// Unity helpers: Vector3 <-> double[] (the service's "unity" frame is Unity's own axes:
// x right, y up, z forward, so vectors map component by component).
#if UNITY_5_3_OR_NEWER
using UnityEngine;

namespace Exoserve
{
    public static class UnityExtensions
    {
        public static double[] ToArray(this Vector3 v) { return new double[] { v.x, v.y, v.z }; }

        public static Vector3 ToVector3(this double[] a) { return new Vector3((float)a[0], (float)a[1], (float)a[2]); }

        /// <summary>Row i of a 3x3 answer matrix (e.g. cartesian_stiffness) as a Vector3.</summary>
        public static Vector3 Row(this double[][] m, int i) { return m[i].ToVector3(); }

        public static BandTarget Band(Vector3 anchor, double stiffness)
        {
            return new BandTarget { Anchor = anchor.ToArray(), Stiffness = stiffness };
        }
    }
}
#endif
