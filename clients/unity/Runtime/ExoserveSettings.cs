// The settings of a lab's exoskeleton link as an asset (Assets > Create > Exoserve > Settings):
// one asset per rig, shared by scenes and by the drop-in component ExoserveHaptics.
#if UNITY_5_3_OR_NEWER
using System.Collections.Generic;
using UnityEngine;

namespace Exoserve
{
    [CreateAssetMenu(fileName = "ExoserveSettings", menuName = "Exoserve/Settings", order = 1)]
    public class ExoserveSettings : ScriptableObject
    {
        [Header("Service")]
        [Tooltip("The service, e.g. http://192.168.1.20:8000 (Unity 2022.1+: plain http:// to a LAN host "
                 + "needs Player > Allow downloads over HTTP)")]
        public string serviceUrl = "http://127.0.0.1:8000";
        [Tooltip("Sent as X-API-Key; empty: none")]
        public string apiKey = "";
        [Tooltip("Per request [s]: past it a stream message fails and the stream is reopened")]
        public float timeoutSeconds = 0.5f;

        [Header("Exoskeleton")]
        public Arm arm = Arm.Right;
        [Tooltip("smooth: small pressure steps for slow valves; min_pressure: the least total pressure")]
        public Objective objective = Objective.Smooth;
        [Tooltip("Plans asked per second at most [Hz]; 0: one per frame. It must leave a plan "
                 + "sooner than session.StaleAfterSeconds")]
        public float planRateHz = 0f;

        [Header("Safety (PlanSession): staleness [s], safe pressure [kPa], ramp and MaxRate [kPa/s], reconnects [s]")]
        public SessionOptions session = new SessionOptions();

        [Header("Drawing (in builds and headsets)")]
        [Tooltip("Draw the band (LineRenderer) and the stiffness ellipsoid (a sphere mesh) at runtime")]
        public bool drawAtRuntime = true;
        [Tooltip("Softest semi-axis of the drawn ellipsoid [m]")]
        public float ellipsoidSize = 0.1f;
        [Tooltip("Optional: the band's material (else an unlit one the build contains)")]
        public Material bandMaterial;
        [Tooltip("Optional: the ellipsoid's material (a transparent one suits it)")]
        public Material ellipsoidMaterial;

        /// <summary>What is wrong with these settings (empty: usable); see SettingsCheck.</summary>
        public List<string> Problems()
        {
            return SettingsCheck.Problems(serviceUrl, timeoutSeconds, planRateHz, session,
                                          string.IsNullOrEmpty(apiKey) ? null : apiKey);
        }

        /// <summary>The client these settings describe (dispose it with the session).</summary>
        public ExoserveClient CreateClient()
        {
            return new ExoserveClient(serviceUrl, string.IsNullOrEmpty(apiKey) ? null : apiKey, timeoutSeconds);
        }
    }
}
#endif
