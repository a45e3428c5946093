// A stand-in for UnityEngine.dll with exactly the API surface the package uses, so that
// Runtime/ and Samples~/ compile under Mono with UNITY_5_3_OR_NEWER defined (tests/test_clients.py).
// Behaviour is the minimum the harness needs; it is not Unity.
using System;

namespace UnityEngine
{
    public struct Vector3
    {
        public float x, y, z;
        public Vector3(float x, float y, float z) { this.x = x; this.y = y; this.z = z; }
        public static Vector3 operator -(Vector3 a, Vector3 b) { return new Vector3(a.x - b.x, a.y - b.y, a.z - b.z); }
    }

    public class Object { }

    public class Component : Object { }

    public class Transform : Component
    {
        public Vector3 position;
        /// <summary>World to local: a translation only in this stand-in.</summary>
        public Vector3 InverseTransformPoint(Vector3 p) { return p - position; }
    }

    public class Behaviour : Component { }

    public class MonoBehaviour : Behaviour { }

    [AttributeUsage(AttributeTargets.Field)]
    public class TooltipAttribute : Attribute
    {
        public TooltipAttribute(string tooltip) { }
    }

    public static class Debug
    {
        public static void LogWarning(object message) { Console.Error.WriteLine("warning: " + message); }
    }
}
