// Window > Exoserve > Test connection: the service's health, the key, the model and the
// round-trip time, for the URL and key of an ExoserveSettings asset (or typed in). The checks
// are Runtime/ConnectionCheck.cs, stepped from the Editor's update loop; this window only shows
// them. Editor only (Exoserve.Client.Editor.asmdef).
using UnityEditor;
using UnityEngine;

namespace Exoserve.Editor
{
    public sealed class ConnectionWindow : EditorWindow
    {
        [SerializeField] ExoserveSettings settings;
        [SerializeField] string serviceUrl = "http://127.0.0.1:8000";
        [SerializeField] string apiKey = "";
        [SerializeField] Arm arm = Arm.Right;
        ExoserveClient client;
        ConnectionCheck check;
        string refused;  // why the typed-in settings make no client, or null

        [MenuItem("Window/Exoserve/Test connection")]
        public static void Open()
        {
            GetWindow<ConnectionWindow>("Exoserve connection");
        }

        void OnEnable() { EditorApplication.update += Step; }

        void OnDisable()
        {
            EditorApplication.update -= Step;
            Stop();
        }

        void Step()
        {
            if (check == null) return;
            check.Step();
            Repaint();
            if (check.Done) Stop(keepReport: true);
        }

        void Stop(bool keepReport = false)
        {
            if (check != null) check.Dispose();
            if (client != null) client.Dispose();
            client = null;
            if (!keepReport) check = null;
        }

        void OnGUI()
        {
            settings = (ExoserveSettings)EditorGUILayout.ObjectField("Settings asset", settings, typeof(ExoserveSettings), false);
            using (new EditorGUI.DisabledScope(settings != null))
            {
                serviceUrl = EditorGUILayout.TextField("Service URL", settings != null ? settings.serviceUrl : serviceUrl);
                apiKey = EditorGUILayout.PasswordField("API key", settings != null ? settings.apiKey : apiKey);
                arm = (Arm)EditorGUILayout.EnumPopup("Arm", settings != null ? settings.arm : arm);
            }
            using (new EditorGUI.DisabledScope(client != null))
            {
                if (GUILayout.Button(client != null ? "Checking..." : "Test connection"))
                {
                    Stop();
                    refused = null;
                    try
                    {
                        client = settings != null
                            ? settings.CreateClient()
                            : new ExoserveClient(serviceUrl, string.IsNullOrEmpty(apiKey) ? null : apiKey, 5.0);
                        check = new ConnectionCheck(client, arm);
                    }
                    catch (System.ArgumentException e)  // the URL, the key or the timeout: what to fix
                    {
                        Stop();
                        refused = e.Message;
                    }
                    // The controls below change with the click: end this pass, so that its Layout
                    // and Repaint events see the same controls (Unity's pattern for a button).
                    GUIUtility.ExitGUI();
                }
            }
            if (refused != null) EditorGUILayout.HelpBox(refused, MessageType.Error);
            if (check == null) return;
            foreach (var item in new[] { check.Health, check.Key, check.Model })
            {
                var type = item.Outcome == CheckOutcome.Passed ? MessageType.Info
                    : item.Outcome == CheckOutcome.Failed ? MessageType.Error : MessageType.None;
                EditorGUILayout.HelpBox(item.ToString(), type);
            }
            if (check.RoundTripsMs.Count > 0)
                EditorGUILayout.LabelField("Round trip (GET /v1/health)",
                                           check.RoundTripMedianMs.ToString("0.0") + " ms median, "
                                           + check.RoundTripMaxMs.ToString("0.0") + " ms worst of " + check.RoundTripsMs.Count);
        }
    }
}
