// The stiffness ellipsoid of a symmetric 3x3 stiffness matrix (a plan's cartesian_stiffness):
// its principal stiffnesses and a right-handed basis of axes, like /v1/stiffness's ellipsoid,
// computed here so a plan answer can be drawn without a second request.
using System;

namespace Exoserve
{
    public static class Ellipsoid
    {
        /// <summary>Principal stiffnesses k (ascending, N/m) and unit axes (axes[i] belongs to
        /// k[i]; the rows form a right-handed basis, det +1) of the symmetric matrix
        /// <paramref name="stiffness"/> [N/m], by cyclic Jacobi rotations.</summary>
        public static EllipsoidOut FromStiffness(double[][] stiffness)
        {
            var a = new double[3, 3];
            for (int i = 0; i < 3; i++)
                for (int j = 0; j < 3; j++)
                    a[i, j] = 0.5 * (stiffness[i][j] + stiffness[j][i]);
            var v = new double[3, 3] { { 1, 0, 0 }, { 0, 1, 0 }, { 0, 0, 1 } };
            for (int sweep = 0; sweep < 50; sweep++)
            {
                double off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2];
                double scale = a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2] + 2 * off;
                if (off <= 1e-30 * scale || off == 0) break;
                for (int p = 0; p < 2; p++)
                    for (int q = p + 1; q < 3; q++)
                    {
                        if (a[p, q] == 0) continue;
                        double theta = (a[q, q] - a[p, p]) / (2 * a[p, q]);
                        double t = Math.Sign(theta == 0 ? 1 : theta) / (Math.Abs(theta) + Math.Sqrt(theta * theta + 1));
                        double c = 1 / Math.Sqrt(t * t + 1), s = t * c;
                        for (int k = 0; k < 3; k++)  // A <- A J
                        {
                            double akp = a[k, p], akq = a[k, q];
                            a[k, p] = c * akp - s * akq;
                            a[k, q] = s * akp + c * akq;
                        }
                        for (int k = 0; k < 3; k++)  // A <- J' A
                        {
                            double apk = a[p, k], aqk = a[q, k];
                            a[p, k] = c * apk - s * aqk;
                            a[q, k] = s * apk + c * aqk;
                        }
                        for (int k = 0; k < 3; k++)  // V <- V J
                        {
                            double vkp = v[k, p], vkq = v[k, q];
                            v[k, p] = c * vkp - s * vkq;
                            v[k, q] = s * vkp + c * vkq;
                        }
                    }
            }
            var order = new[] { 0, 1, 2 };
            Array.Sort(new[] { a[0, 0], a[1, 1], a[2, 2] }, order);
            var result = new EllipsoidOut { Stiffness = new double[3], Axes = new double[3][] };
            for (int i = 0; i < 3; i++)
            {
                int j = order[i];
                result.Stiffness[i] = a[j, j];
                result.Axes[i] = new[] { v[0, j], v[1, j], v[2, j] };
            }
            var x = result.Axes[0];
            var y = result.Axes[1];
            var z = result.Axes[2];
            double det = x[0] * (y[1] * z[2] - y[2] * z[1]) - x[1] * (y[0] * z[2] - y[2] * z[0])
                         + x[2] * (y[0] * z[1] - y[1] * z[0]);
            if (det < 0)
                for (int k = 0; k < 3; k++) z[k] = -z[k];  // an axis's sign is free: make it a rotation
            return result;
        }

        /// <summary>Semi-axes of the energy ellipsoid (the hand's displacements that store the same
        /// energy): ∝ 1/√k, so a soft direction is long, scaled so the softest is
        /// <paramref name="size"/> [m]. Null if a stiffness is not positive (an unstable pose).
        /// </summary>
        public static double[] SemiAxes(EllipsoidOut ellipsoid, double size)
        {
            var k = ellipsoid.Stiffness;
            double min = Math.Min(k[0], Math.Min(k[1], k[2]));
            if (!(min > 0)) return null;
            return new[] { size * Math.Sqrt(min / k[0]), size * Math.Sqrt(min / k[1]), size * Math.Sqrt(min / k[2]) };
        }

        /// <summary>The unit quaternion (x, y, z, w) of the rotation whose columns are axes[0..2]
        /// (local x, y, z onto the axes). The axes must be a right-handed orthonormal basis.</summary>
        public static double[] Quaternion(double[][] axes)
        {
            // R[i][j] = axes[j][i]; Shepperd's method, the largest pivot first.
            double m00 = axes[0][0], m11 = axes[1][1], m22 = axes[2][2];
            double m01 = axes[1][0], m10 = axes[0][1];
            double m02 = axes[2][0], m20 = axes[0][2];
            double m12 = axes[2][1], m21 = axes[1][2];
            double trace = m00 + m11 + m22;
            double x, y, z, w;
            if (trace > 0)
            {
                double s = 2 * Math.Sqrt(trace + 1);
                w = s / 4; x = (m21 - m12) / s; y = (m02 - m20) / s; z = (m10 - m01) / s;
            }
            else if (m00 > m11 && m00 > m22)
            {
                double s = 2 * Math.Sqrt(1 + m00 - m11 - m22);
                w = (m21 - m12) / s; x = s / 4; y = (m01 + m10) / s; z = (m02 + m20) / s;
            }
            else if (m11 > m22)
            {
                double s = 2 * Math.Sqrt(1 + m11 - m00 - m22);
                w = (m02 - m20) / s; x = (m01 + m10) / s; y = s / 4; z = (m12 + m21) / s;
            }
            else
            {
                double s = 2 * Math.Sqrt(1 + m22 - m00 - m11);
                w = (m10 - m01) / s; x = (m02 + m20) / s; y = (m12 + m21) / s; z = s / 4;
            }
            double n = Math.Sqrt(x * x + y * y + z * z + w * w);
            return new[] { x / n, y / n, z / n, w / n };
        }
    }
}
