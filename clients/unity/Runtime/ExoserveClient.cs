// exoserve C# client: every endpoint of the v1 contract and the WebSocket stream.
// HTTP goes through an IHttpTransport (Transport.cs: UnityWebRequest in Unity, HttpClient
// elsewhere); the stream through an IStreamSocket (StreamSocket.cs: System.Net.WebSockets on
// desktop and mobile, the browser's WebSocket in WebGL). The core compiles without Unity;
// Unity-only code is behind UNITY_5_3_OR_NEWER.
using System;
using System.Collections.Generic;
using System.Threading;
using System.Threading.Tasks;
using Newtonsoft.Json;
using Newtonsoft.Json.Linq;

namespace Exoserve
{
    /// <summary>An error answer of the service; Detail says what to fix.</summary>
    public class ExoserveException : Exception
    {
        public readonly int StatusCode;
        public readonly string Detail;

        public ExoserveException(int statusCode, string detail)
            : base(statusCode + ": " + detail)
        {
            StatusCode = statusCode;
            Detail = detail;
        }
    }

    /// <summary>Every endpoint of the v1 contract. Each call takes an optional CancellationToken
    /// (e.g. cancelled in OnDestroy) and fails after the client's timeout with TimeoutException;
    /// an error answer raises ExoserveException with the service's detail; StatusCode 0 means no
    /// answer of the service's came (refused, reset, or an answer that is not its JSON: a
    /// proxy's page; the Detail says which). From Unity, call on the main thread.</summary>
    public class ExoserveClient : IDisposable
    {
        readonly IHttpTransport transport;
        readonly bool ownsTransport;
        readonly string baseUrl;
        readonly string apiKey;
        readonly Dictionary<string, string> headers;
        readonly Func<IStreamSocket> streamSocket;
        public readonly TimeSpan Timeout;
        static readonly JsonSerializerSettings Json = new JsonSerializerSettings
        {
            NullValueHandling = NullValueHandling.Include,
            FloatFormatHandling = FloatFormatHandling.String,  // a NaN is sent as "NaN": a clear 422
        };

        /// <param name="baseUrl">e.g. http://127.0.0.1:8000</param>
        /// <param name="apiKey">sent as X-API-Key when not null</param>
        /// <param name="timeoutSeconds">per request [s] (in a WebGL player rounded up to whole
        /// seconds: there UnityWebRequest.timeout is the only timer)</param>
        /// <param name="transport">HTTP implementation; default: UnityWebRequest inside Unity,
        /// HttpClient elsewhere. The client disposes only a transport it made.</param>
        /// <param name="streamSocket">makes the plan stream's socket; default: the browser's
        /// WebSocket (the package's .jslib) in a WebGL player, ClientWebSocket elsewhere</param>
        public ExoserveClient(string baseUrl = "http://127.0.0.1:8000", string apiKey = null,
                              double timeoutSeconds = 10.0, IHttpTransport transport = null,
                              Func<IStreamSocket> streamSocket = null)
        {
            this.streamSocket = streamSocket ?? StreamSockets.Create;
            // Checked here, not at the first request: a wrong setting fails where it is made
            // (SettingsCheck.ClientProblems: the same words as the settings asset's check).
            var problems = SettingsCheck.ClientProblems(baseUrl, apiKey, timeoutSeconds);
            if (problems.Count > 0)
            {
                var why = string.Join("; ", problems.ToArray());
                if (!(timeoutSeconds > 0) || !(timeoutSeconds <= SettingsCheck.MaxTimeoutSeconds))
                    throw new ArgumentOutOfRangeException("timeoutSeconds", why);
                throw new ArgumentException(why, problems[0].StartsWith("apiKey") ? "apiKey" : "baseUrl");
            }
            var uri = new Uri(baseUrl);
            // The scheme and host in lower case (Uri's own spelling): the stream's URL swaps the
            // scheme, which an "HTTP://" spelling would have kept.
            this.baseUrl = (uri.GetLeftPart(UriPartial.Authority) + uri.AbsolutePath).TrimEnd('/');
            this.apiKey = apiKey;
            Timeout = TimeSpan.FromSeconds(timeoutSeconds);
            ownsTransport = transport == null;
            this.transport = transport ?? DefaultTransport();
            if (apiKey != null) headers = new Dictionary<string, string> { { "X-API-Key", apiKey } };
        }

        static IHttpTransport DefaultTransport()
        {
#if UNITY_5_3_OR_NEWER
            return new UnityWebRequestTransport();
#else
            return new HttpClientTransport();
#endif
        }

        public string BaseUrl { get { return baseUrl; } }

        /// <summary>A key is sent (X-API-Key, or ?api_key= on a browser's stream).</summary>
        public bool HasApiKey { get { return apiKey != null; } }

        public void Dispose() { if (ownsTransport) transport.Dispose(); }

        public Task<Health> HealthAsync(CancellationToken cancel = default(CancellationToken))
        {
            return Send<Health>("GET", "v1/health", null, cancel);
        }

        public Task<ModelInfo> ModelAsync(CancellationToken cancel = default(CancellationToken))
        {
            return Send<ModelInfo>("GET", "v1/model", null, cancel);
        }

        public Task<KinematicsResponse> KinematicsAsync(KinematicsRequest request,
                                                        CancellationToken cancel = default(CancellationToken))
        {
            return Send<KinematicsResponse>("POST", "v1/kinematics", request, cancel);
        }

        public Task<StiffnessResponse> StiffnessAsync(StiffnessRequest request,
                                                      CancellationToken cancel = default(CancellationToken))
        {
            return Send<StiffnessResponse>("POST", "v1/stiffness", request, cancel);
        }

        public Task<PlanResponse> PlanAsync(PlanRequest request, CancellationToken cancel = default(CancellationToken))
        {
            return Send<PlanResponse>("POST", "v1/plan", request, cancel);
        }

        /// <summary>POST /v1/plan with a body already serialised (Serialize): PlanSession
        /// serialises each request once, for the log of what it sent and for the wire.</summary>
        public Task<PlanResponse> PlanJsonAsync(string json, CancellationToken cancel = default(CancellationToken))
        {
            if (json == null) throw new ArgumentNullException("json");
            var exchange = transport.SendAsync("POST", baseUrl + "/v1/plan", json, headers, Timeout, cancel);
            return Read<PlanResponse>(exchange);
        }

        public Task<TrajectoryResponse> PlanTrajectoryAsync(TrajectoryRequest request,
                                                            CancellationToken cancel = default(CancellationToken))
        {
            return Send<TrajectoryResponse>("POST", "v1/plan/trajectory", request, cancel);
        }

        /// <summary>Whether this platform has the WebSocket stream: everywhere (ClientWebSocket;
        /// in a WebGL player the browser's WebSocket, through the package's .jslib).</summary>
        public static bool StreamSupported { get { return true; } }

        /// <summary>Open the WebSocket stream (one plan per message).</summary>
        public async Task<PlanStream> OpenStreamAsync(CancellationToken cancel = default(CancellationToken))
        {
            var stream = new PlanStream(baseUrl, apiKey, Timeout, streamSocket());
            try
            {
                await stream.ConnectAsync(cancel).ConfigureAwait(Continuations.OnContext);
            }
            catch (Exception)
            {
                stream.Dispose();
                throw;
            }
            return stream;
        }

        /// <summary>Serialise now (on the caller's thread: the request may change after), then
        /// send.</summary>
        Task<T> Send<T>(string method, string path, object body, CancellationToken cancel)
        {
            string text = body == null ? null : Serialize(body);
            var exchange = transport.SendAsync(method, baseUrl + "/" + path, text, headers, Timeout, cancel);
            return Read<T>(exchange);
        }

        static async Task<T> Read<T>(Task<HttpAnswer> exchange)
        {
            var answer = await exchange.ConfigureAwait(Continuations.OnContext);
            if (answer.StatusCode >= 400 || answer.StatusCode < 200)
                throw new ExoserveException(answer.StatusCode, DetailOf(answer.Text));
            try
            {
                var value = JsonConvert.DeserializeObject<T>(answer.Text, Json);
                if (value == null) throw new JsonSerializationException("an empty answer");
                return value;
            }
            catch (JsonException e)
            {
                throw Unreadable(answer.Text, e);
            }
        }

        /// <summary>An answer that is not the service's JSON (a proxy's page, a cut answer): a
        /// failure of the link (StatusCode 0), with what came.</summary>
        internal static ExoserveException Unreadable(string text, Exception why)
        {
            string head = text == null ? "nothing" : text.Length > 120 ? text.Substring(0, 120) + "..." : text;
            return new ExoserveException(0, "the answer is not exoserve's JSON (" + why.Message + "): '" + head + "'");
        }

        internal static string DetailOf(string text)
        {
            try
            {
                var detail = JObject.Parse(text)["detail"];
                return detail == null ? text : detail.ToString();
            }
            catch (JsonException) { return text; }
        }

        /// <summary>The request's JSON exactly as the client sends it.</summary>
        public static string Serialize(object body) { return JsonConvert.SerializeObject(body, Json); }
    }

    /// <summary>/v1/plan/stream: send a StreamRequest, receive its StreamAnswer, one message at
    /// a time, over an IStreamSocket (StreamSocket.cs: ClientWebSocket, or the browser's WebSocket
    /// in a WebGL player). An error answer raises ExoserveException and leaves the connection
    /// open; a timeout or a cancellation aborts the socket (IsOpen turns false: open a new
    /// stream).</summary>
    public class PlanStream : IDisposable
    {
        readonly IStreamSocket socket;
        readonly Uri uri;
        readonly string apiKey;
        readonly TimeSpan timeout;
        long nextId;

        internal PlanStream(string baseUrl, string apiKey, TimeSpan timeout, IStreamSocket socket)
        {
            var http = new Uri(baseUrl + "/v1/plan/stream");
            uri = new UriBuilder(http) { Scheme = http.Scheme == "https" ? "wss" : "ws" }.Uri;
            this.apiKey = apiKey;
            this.timeout = timeout;
            this.socket = socket;
        }

        /// <summary>Open, and neither closed nor aborted.</summary>
        public bool IsOpen { get { return socket.IsOpen; } }

        /// <summary>The socket under the stream.</summary>
        public IStreamSocket Socket { get { return socket; } }

        internal Task ConnectAsync(CancellationToken cancel)
        {
            return socket.ConnectAsync(uri, apiKey, timeout, cancel);
        }

        /// <summary>Plan one message. Without an id the stream numbers the messages.</summary>
        public async Task<StreamAnswer> PlanAsync(StreamRequest request,
                                                  CancellationToken cancel = default(CancellationToken))
        {
            if (request == null) throw new ArgumentNullException("request");
            string json;
            if (request.Id != null) json = ExoserveClient.Serialize(request);
            else
            {
                // The stream's own number goes on the wire; the caller's object is left as it was.
                request.Id = ++nextId;
                try { json = ExoserveClient.Serialize(request); }
                finally { request.Id = null; }
            }
            var text = await SendRawAsync(json, cancel).ConfigureAwait(Continuations.OnContext);
            return Read(text);
        }

        /// <summary>Plan a message already serialised (ExoserveClient.Serialize).</summary>
        public async Task<StreamAnswer> PlanJsonAsync(string json, CancellationToken cancel = default(CancellationToken))
        {
            return Read(await SendRawAsync(json, cancel).ConfigureAwait(Continuations.OnContext));
        }

        static StreamAnswer Read(string text)
        {
            JObject json;
            int code = 422;
            string detail = null;
            try
            {
                json = JObject.Parse(text);
                var error = json["error"];
                if (error == null) return json.ToObject<StreamAnswer>();
                if (!(error is JObject)) throw new JsonSerializationException("its error is not an object");
                var status = json["status_code"] as JValue;
                if (status != null && status.Type == JTokenType.Integer) code = (int)status;
                var said = error["detail"];
                detail = said == null ? error.ToString() : said.ToString();
            }
            catch (Exception e)
            {
                if (e is JsonException || e is InvalidCastException || e is OverflowException || e is ArgumentException)
                    throw ExoserveClient.Unreadable(text, e);
                throw;
            }
            throw new ExoserveException(code, detail);
        }

        /// <summary>Send one text message as is and return the answer's text (within the
        /// client's timeout).</summary>
        public Task<string> SendRawAsync(string text, CancellationToken cancel = default(CancellationToken))
        {
            return socket.ExchangeAsync(text, timeout, cancel);
        }

        /// <summary>Closes without waiting (never blocks the caller, e.g. Unity's main thread).
        /// </summary>
        public void Dispose() { socket.Dispose(); }
    }
}
