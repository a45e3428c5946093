// Sample: a hand pulled by a virtual rubber band. Each frame it sends the arm's joint angles and
// the band's anchor (relative to the exoskeleton's base, Unity axes, metres) over the WebSocket
// stream and applies the returned muscle pressures to the valve controller (here: shown in the
// inspector).
#if UNITY_5_3_OR_NEWER
using System.Threading.Tasks;
using UnityEngine;

namespace Exoserve.Samples
{
    public class RubberBandHand : MonoBehaviour
    {
        public string serviceUrl = "http://127.0.0.1:8000";
        public string apiKey = "";
        [Tooltip("Placed at the exoskeleton's torso frame (midway between the shoulders), "
                 + "Unity axes: the service's 'unity' frame is this Transform's local frame")]
        public Transform robotBase;
        public Transform anchor;                       // the band's fixed end
        public float bandStiffness = 100f;             // N/m
        [Tooltip("Joint angles J1..J4 in radians, e.g. from the exoskeleton's encoders")]
        public double[] jointAngles = { 0.7, 0.26, 0.78, 0.17 };
        public double[] pressureA = new double[4];     // kPa, last answer
        public double[] pressureB = new double[4];     // kPa, last answer
        public string status;

        ExoserveClient client;
        PlanStream stream;
        Task<StreamAnswer> pending;

        async void Start()
        {
            client = new ExoserveClient(serviceUrl, string.IsNullOrEmpty(apiKey) ? null : apiKey, 2.0);
            stream = await client.OpenStreamAsync();
        }

        void Update()
        {
            if (stream == null || anchor == null || robotBase == null) return;
            if (pending != null)
            {
                if (!pending.IsCompleted) return;       // one request in flight at a time
                if (pending.IsFaulted) Debug.LogWarning(pending.Exception.InnerException.Message);
                else Apply(pending.Result);
            }
            pending = stream.PlanAsync(new StreamRequest
            {
                Frame = Frames.Unity,
                Q = jointAngles,
                // Positions relative to the robot base, in Unity axes (metres).
                Target = UnityExtensions.Band(robotBase.InverseTransformPoint(anchor.position), bandStiffness),
                Objective = "smooth",                   // small pressure steps for slow valves
            });
        }

        void Apply(StreamAnswer answer)
        {
            pressureA = answer.PressureA;
            pressureB = answer.PressureB;
            status = answer.Status;
            // Send pressureA / pressureB to the valve controller here.
        }

        void OnDestroy()
        {
            if (stream != null) stream.Dispose();
            if (client != null) client.Dispose();
        }
    }
}
#endif
