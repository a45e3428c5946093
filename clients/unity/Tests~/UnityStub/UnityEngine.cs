// A stand-in for UnityEngine.dll with exactly the API surface the package uses, so that
// Runtime/ and Samples~/ compile under Mono with UNITY_5_3_OR_NEWER defined and the sample's
// lifecycle runs outside Unity (tests/test_unity_sample.py). The maths follows Unity's documented
// conventions (column vectors, Hamilton quaternions, TRS = T * R * S). UnityWebRequest does real
// HTTP through HttpClient and behaves as Unity's does where the package depends on it: its
// completed event runs on the thread that sent it when that thread has a SynchronizationContext
// (the lifecycle driver's frame loop pumps one, as Unity's player loop does), else on a pool
// thread; its timeout (whole seconds) ends the request with "Request timeout"; and, like Unity
// 2022.1+ with the default Player setting, SendWebRequest throws "Insecure connection not
// allowed" for plain http:// to a host other than localhost. It records what the tests look at
// (GUI labels, Gizmos calls, log lines, requests). It is not Unity.
using System;
using System.Collections.Generic;
using System.Threading;
using System.Threading.Tasks;

namespace UnityEngine
{
    public struct Vector3
    {
        public float x, y, z;
        public Vector3(float x, float y, float z) { this.x = x; this.y = y; this.z = z; }
        public static Vector3 zero { get { return new Vector3(0, 0, 0); } }
        public static Vector3 one { get { return new Vector3(1, 1, 1); } }
        public static Vector3 right { get { return new Vector3(1, 0, 0); } }
        public static Vector3 up { get { return new Vector3(0, 1, 0); } }
        public static Vector3 forward { get { return new Vector3(0, 0, 1); } }
        public static Vector3 operator -(Vector3 a, Vector3 b) { return new Vector3(a.x - b.x, a.y - b.y, a.z - b.z); }
        public override string ToString() { return "(" + x + ", " + y + ", " + z + ")"; }
    }

    public struct Vector4
    {
        public float x, y, z, w;
        public Vector4(float x, float y, float z, float w) { this.x = x; this.y = y; this.z = z; this.w = w; }
    }

    public struct Quaternion
    {
        public float x, y, z, w;
        public Quaternion(float x, float y, float z, float w) { this.x = x; this.y = y; this.z = z; this.w = w; }
        public static Quaternion identity { get { return new Quaternion(0, 0, 0, 1); } }

        /// <summary>Rotate v: q v q*.</summary>
        public static Vector3 operator *(Quaternion q, Vector3 v)
        {
            // v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
            float cx = q.y * v.z - q.z * v.y, cy = q.z * v.x - q.x * v.z, cz = q.x * v.y - q.y * v.x;
            float dx = q.y * cz - q.z * cy, dy = q.z * cx - q.x * cz, dz = q.x * cy - q.y * cx;
            return new Vector3(v.x + 2 * (q.w * cx + dx), v.y + 2 * (q.w * cy + dy), v.z + 2 * (q.w * cz + dz));
        }
    }

    public struct Matrix4x4
    {
        readonly float[] m;  // row-major

        Matrix4x4(float[] m) { this.m = m; }

        float[] M { get { return m ?? new float[16]; } }

        public float this[int row, int column]
        {
            get { return M[row * 4 + column]; }
            set
            {
                if (m == null) throw new InvalidOperationException("use Matrix4x4.identity");
                m[row * 4 + column] = value;
            }
        }

        public static Matrix4x4 identity
        {
            get { return new Matrix4x4(new float[] { 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1 }); }
        }

        public Vector4 GetColumn(int j) { return new Vector4(this[0, j], this[1, j], this[2, j], this[3, j]); }

        public Vector3 MultiplyPoint3x4(Vector3 p)
        {
            return new Vector3(this[0, 0] * p.x + this[0, 1] * p.y + this[0, 2] * p.z + this[0, 3],
                               this[1, 0] * p.x + this[1, 1] * p.y + this[1, 2] * p.z + this[1, 3],
                               this[2, 0] * p.x + this[2, 1] * p.y + this[2, 2] * p.z + this[2, 3]);
        }

        public static Matrix4x4 operator *(Matrix4x4 a, Matrix4x4 b)
        {
            var r = new float[16];
            for (int i = 0; i < 4; i++)
                for (int j = 0; j < 4; j++)
                {
                    float s = 0;
                    for (int k = 0; k < 4; k++) s += a[i, k] * b[k, j];
                    r[i * 4 + j] = s;
                }
            return new Matrix4x4(r);
        }

        /// <summary>Translation * rotation * scale.</summary>
        public static Matrix4x4 TRS(Vector3 pos, Quaternion q, Vector3 s)
        {
            var ex = q * Vector3.right;
            var ey = q * Vector3.up;
            var ez = q * Vector3.forward;
            var r = identity;
            r[0, 0] = ex.x * s.x; r[1, 0] = ex.y * s.x; r[2, 0] = ex.z * s.x;
            r[0, 1] = ey.x * s.y; r[1, 1] = ey.y * s.y; r[2, 1] = ey.z * s.y;
            r[0, 2] = ez.x * s.z; r[1, 2] = ez.y * s.z; r[2, 2] = ez.z * s.z;
            r[0, 3] = pos.x; r[1, 3] = pos.y; r[2, 3] = pos.z;
            return r;
        }
    }

    public struct Color
    {
        public float r, g, b, a;
        public Color(float r, float g, float b, float a) { this.r = r; this.g = g; this.b = b; this.a = a; }
        public static Color yellow { get { return new Color(1, 0.92f, 0.016f, 1); } }
        public static Color red { get { return new Color(1, 0, 0, 1); } }
        public static Color cyan { get { return new Color(0, 1, 1, 1); } }
    }

    public struct Rect
    {
        public float x, y, width, height;
        public Rect(float x, float y, float width, float height)
        {
            this.x = x; this.y = y; this.width = width; this.height = height;
        }
    }

    public class Object
    {
        public string name { get; set; }
        public static readonly List<Object> Destroyed = new List<Object>();

        /// <summary>Records what was destroyed (Unity destroys it at the end of the frame).</summary>
        public static void Destroy(Object obj)
        {
            lock (Destroyed) Destroyed.Add(obj);
            var go = obj as GameObject;
            if (go != null) go.SetActive(false);
        }
    }

    public class Component : Object
    {
        public GameObject gameObject { get; internal set; }
        public Transform transform { get { return gameObject != null ? gameObject.transform : this as Transform; } }
    }

    public enum PrimitiveType { Sphere, Capsule, Cylinder, Cube, Plane, Quad }

    /// <summary>A GameObject with its Transform and components; CreatePrimitive(Sphere) gives a
    /// MeshRenderer and a SphereCollider, as Unity's (its mesh has radius 0.5).</summary>
    public class GameObject : Object
    {
        readonly List<Component> components = new List<Component>();
        public static readonly List<GameObject> Created = new List<GameObject>();
        public readonly Transform transform;
        public PrimitiveType? Primitive { get; private set; }
        public bool activeSelf { get; private set; }

        public GameObject(string name)
        {
            this.name = name;
            activeSelf = true;
            transform = new Transform { gameObject = this };
            components.Add(transform);
            lock (Created) Created.Add(this);
        }

        public static GameObject CreatePrimitive(PrimitiveType type)
        {
            var go = new GameObject(type.ToString()) { Primitive = type };
            go.AddComponent<MeshRenderer>();
            if (type == PrimitiveType.Sphere) go.AddComponent<SphereCollider>();
            return go;
        }

        public T AddComponent<T>() where T : Component, new()
        {
            var c = new T { gameObject = this };
            components.Add(c);
            return c;
        }

        public T GetComponent<T>() where T : class
        {
            foreach (var c in components)
                if (c is T && !Destroyed.Contains(c)) return c as T;
            return null;
        }

        public void SetActive(bool value) { activeSelf = value; }
    }

    public class Shader : Object
    {
        /// <summary>The shaders this "build" contains.</summary>
        public static readonly List<string> Included = new List<string> { "Unlit/Color", "Sprites/Default", "Standard" };

        public static Shader Find(string name) { return Included.Contains(name) ? new Shader { name = name } : null; }
    }

    public class Material : Object
    {
        readonly Dictionary<string, Color> colours = new Dictionary<string, Color>();
        public readonly Shader shader;

        public Material(Shader shader) { this.shader = shader; }

        public Color color
        {
            get { return colours.ContainsKey("_Color") ? colours["_Color"] : new Color(1, 1, 1, 1); }
            set { colours["_Color"] = value; }
        }

        public bool HasProperty(string property) { return property == "_Color" || (property == "_BaseColor" && shader != null && shader.name.StartsWith("Universal")); }

        public void SetColor(string property, Color value) { colours[property] = value; }
    }

    public class Renderer : Component
    {
        public bool enabled = true;
        public Material sharedMaterial;
        public Material material { get { return sharedMaterial; } set { sharedMaterial = value; } }
    }

    public class MeshRenderer : Renderer { }

    public class LineRenderer : Renderer
    {
        Vector3[] points = new Vector3[2];
        public bool useWorldSpace = true;
        public float startWidth, endWidth;
        public Color startColor, endColor;

        public int positionCount
        {
            get { return points.Length; }
            set { Array.Resize(ref points, value); }
        }

        public void SetPosition(int index, Vector3 position) { points[index] = position; }

        public Vector3 GetPosition(int index) { return points[index]; }
    }

    public class Collider : Component { }

    public class SphereCollider : Collider { }

    public class ScriptableObject : Object
    {
        public static T CreateInstance<T>() where T : ScriptableObject, new() { return new T { name = typeof(T).Name }; }
    }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class CreateAssetMenuAttribute : Attribute
    {
        public string fileName { get; set; }
        public string menuName { get; set; }
        public int order { get; set; }
    }

    public class Transform : Component
    {
        /// <summary>World position and rotation of a root Transform (the driver sets them).</summary>
        public Vector3 position;
        public Quaternion rotation = Quaternion.identity;
        public Vector3 localPosition;
        public Quaternion localRotation = Quaternion.identity;
        public Vector3 localScale = Vector3.one;
        public Transform parent { get; private set; }

        /// <summary>With worldPositionStays false, as the package calls it: the local values are kept.</summary>
        public void SetParent(Transform p, bool worldPositionStays)
        {
            if (worldPositionStays) throw new NotSupportedException("the stub keeps local values only");
            parent = p;
        }

        /// <summary>A child: parent's matrix * TRS(local); a root: TRS(position, rotation, localScale).</summary>
        public Matrix4x4 localToWorldMatrix
        {
            get
            {
                return parent != null ? parent.localToWorldMatrix * Matrix4x4.TRS(localPosition, localRotation, localScale)
                                      : Matrix4x4.TRS(position, rotation, localScale);
            }
        }

        public Vector3 TransformPoint(Vector3 p) { return localToWorldMatrix.MultiplyPoint3x4(p); }

        /// <summary>World to local of a root, as Unity's: a direction R' d (no scale); a vector
        /// R' d / scale; a point R' (p - position) / scale.</summary>
        public Vector3 InverseTransformDirection(Vector3 d)
        {
            return new Quaternion(-rotation.x, -rotation.y, -rotation.z, rotation.w) * d;
        }

        public Vector3 InverseTransformVector(Vector3 d)
        {
            var r = InverseTransformDirection(d);
            return new Vector3(r.x / localScale.x, r.y / localScale.y, r.z / localScale.z);
        }

        public Vector3 InverseTransformPoint(Vector3 p)
        {
            return InverseTransformVector(p - position);
        }
    }

    public class Behaviour : Component { }

    public class MonoBehaviour : Behaviour { }

    public class PropertyAttribute : Attribute { }

    [AttributeUsage(AttributeTargets.Field)]
    public class TooltipAttribute : PropertyAttribute
    {
        public TooltipAttribute(string tooltip) { }
    }

    [AttributeUsage(AttributeTargets.Field)]
    public class HeaderAttribute : PropertyAttribute
    {
        public HeaderAttribute(string header) { }
    }

    public static class Time
    {
        static readonly System.Diagnostics.Stopwatch Watch = System.Diagnostics.Stopwatch.StartNew();
        public static float realtimeSinceStartup { get { return (float)Watch.Elapsed.TotalSeconds; } }
    }

    public static class Debug
    {
        public static readonly List<string> Warnings = new List<string>();
        public static readonly List<string> Errors = new List<string>();

        public static void LogError(object message)
        {
            lock (Errors) Errors.Add(message.ToString());
            Console.Error.WriteLine("error: " + message);
        }

        public static void LogWarning(object message)
        {
            lock (Warnings) Warnings.Add(message.ToString());
            Console.Error.WriteLine("warning: " + message);
        }
    }

    public static class GUI
    {
        public static string LastLabel;
        public static int Labels;

        public static void Label(Rect position, string text)
        {
            LastLabel = text;
            Labels++;
        }
    }

    public static class Gizmos
    {
        public static Color color;
        public static Matrix4x4 matrix = Matrix4x4.identity;
        public static readonly List<string> Calls = new List<string>();
        public static Matrix4x4 LastSphereMatrix;
        public static Vector3 LastLineFrom, LastLineTo;

        public static void DrawLine(Vector3 from, Vector3 to)
        {
            Calls.Add("line");
            LastLineFrom = from;
            LastLineTo = to;
        }

        public static void DrawWireSphere(Vector3 center, float radius)
        {
            Calls.Add("sphere");
            LastSphereMatrix = matrix;
        }
    }

    public class AsyncOperation
    {
        readonly object gate = new object();
        Action<AsyncOperation> handlers;
        public bool isDone { get; private set; }

        /// <summary>Like Unity: a handler added after the end runs at once.</summary>
        public event Action<AsyncOperation> completed
        {
            add
            {
                bool now;
                lock (gate)
                {
                    now = isDone;
                    if (!now) handlers += value;
                }
                if (now) value(this);
            }
            remove { lock (gate) handlers -= value; }
        }

        internal void Finish(SynchronizationContext context)
        {
            if (context != null) context.Post(_ => Finish(null), null);
            else Finish();
        }

        internal void Finish()
        {
            Action<AsyncOperation> run;
            lock (gate)
            {
                isDone = true;
                run = handlers;
                handlers = null;
            }
            if (run != null) run(this);
        }
    }
}

namespace UnityEngine.Networking
{
    public class UploadHandler : IDisposable
    {
        internal byte[] data;
        public void Dispose() { }
    }

    public class UploadHandlerRaw : UploadHandler
    {
        public UploadHandlerRaw(byte[] data) { this.data = data; }
    }

    public class DownloadHandler : IDisposable
    {
        public string text { get; internal set; }
        public void Dispose() { }
    }

    public class DownloadHandlerBuffer : DownloadHandler { }

    public class UnityWebRequestAsyncOperation : AsyncOperation { }

    public class UnityWebRequest : IDisposable
    {
        public enum Result { InProgress, Success, ConnectionError, ProtocolError, DataProcessingError }

        static readonly System.Net.Http.HttpClient Http =
            new System.Net.Http.HttpClient { Timeout = System.Threading.Timeout.InfiniteTimeSpan };
        public static int Created, Disposed, Aborted;

        readonly string url, method;
        readonly Dictionary<string, string> headers = new Dictionary<string, string>();
        readonly CancellationTokenSource abort = new CancellationTokenSource();

        public UploadHandler uploadHandler;
        public DownloadHandler downloadHandler;
        /// <summary>Seconds; 0: none.</summary>
        public int timeout;
        public Result result { get; private set; }
        public long responseCode { get; private set; }
        public string error { get; private set; }

        public UnityWebRequest(string url, string method)
        {
            this.url = url;
            this.method = method;
            Interlocked.Increment(ref Created);
        }

        public void SetRequestHeader(string name, string value) { headers[name] = value; }

        public UnityWebRequestAsyncOperation SendWebRequest()
        {
            Uri uri;
            if (Uri.TryCreate(url, UriKind.Absolute, out uri) && uri.Scheme == "http" && !uri.IsLoopback)
                throw new InvalidOperationException("Insecure connection not allowed");
            var operation = new UnityWebRequestAsyncOperation();
            var context = SynchronizationContext.Current;
            var limit = new CancellationTokenSource();
            if (timeout > 0) limit.CancelAfter(TimeSpan.FromSeconds(timeout));
            var ended = CancellationTokenSource.CreateLinkedTokenSource(abort.Token, limit.Token);
            Task.Run(async () =>
            {
                try
                {
                    var message = new System.Net.Http.HttpRequestMessage(new System.Net.Http.HttpMethod(method), url);
                    if (uploadHandler != null)
                    {
                        message.Content = new System.Net.Http.ByteArrayContent(uploadHandler.data);
                        string type;
                        if (headers.TryGetValue("Content-Type", out type))
                            message.Content.Headers.TryAddWithoutValidation("Content-Type", type);
                    }
                    foreach (var h in headers)
                        if (h.Key != "Content-Type") message.Headers.TryAddWithoutValidation(h.Key, h.Value);
                    using (var response = await Http.SendAsync(message, ended.Token))
                    {
                        var text = await response.Content.ReadAsStringAsync();
                        responseCode = (long)response.StatusCode;
                        if (downloadHandler != null) downloadHandler.text = text;
                        result = responseCode >= 400 ? Result.ProtocolError : Result.Success;
                        if (result == Result.ProtocolError) error = "HTTP/1.1 " + responseCode;
                    }
                }
                catch (Exception e)
                {
                    result = Result.ConnectionError;
                    error = abort.IsCancellationRequested ? "Request aborted"
                            : limit.IsCancellationRequested ? "Request timeout"
                            : e.GetBaseException().Message;
                }
                ended.Dispose();
                limit.Dispose();
                operation.Finish(context);
            });
            return operation;
        }

        public void Abort()
        {
            Interlocked.Increment(ref Aborted);
            abort.Cancel();
        }

        public void Dispose() { Interlocked.Increment(ref Disposed); }
    }
}

namespace AOT
{
    /// <summary>As UnityEngine.dll's: marks a static method that native code (a WebGL player's
    /// .jslib) calls through a function pointer.</summary>
    [AttributeUsage(AttributeTargets.Method)]
    public sealed class MonoPInvokeCallbackAttribute : Attribute
    {
        public MonoPInvokeCallbackAttribute(Type type) { }
    }
}
