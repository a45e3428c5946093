// exoserve C# client: every endpoint of the v1 contract and the WebSocket stream.
// HTTP goes through an IHttpTransport (Transport.cs: UnityWebRequest in Unity, HttpClient
// elsewhere); the stream uses System.Net.WebSockets (desktop and mobile; not WebGL). The core
// compiles without Unity; Unity-only code is behind UNITY_5_3_OR_NEWER.
using System;
using System.Collections.Generic;
using System.Net.WebSockets;
using System.Text;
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
    /// answer came (refused, reset). From Unity, call on the main thread.</summary>
    public class ExoserveClient : IDisposable
    {
        readonly IHttpTransport transport;
        readonly bool ownsTransport;
        readonly string baseUrl;
        readonly string apiKey;
        readonly Dictionary<string, string> headers;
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
        public ExoserveClient(string baseUrl = "http://127.0.0.1:8000", string apiKey = null,
                              double timeoutSeconds = 10.0, IHttpTransport transport = null)
        {
            if (!(timeoutSeconds > 0)) throw new ArgumentOutOfRangeException("timeoutSeconds", "must be > 0 s");
            this.baseUrl = baseUrl.TrimEnd('/');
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

        /// <summary>Whether this platform has the WebSocket stream: not WebGL builds, where
        /// ClientWebSocket has no network (PlanSession then plans over HTTP).</summary>
        public static bool StreamSupported
        {
            get
            {
#if UNITY_WEBGL && !UNITY_EDITOR
                return false;
#else
                return true;
#endif
            }
        }

        /// <summary>Open the WebSocket stream (one plan per message).</summary>
        public async Task<PlanStream> OpenStreamAsync(CancellationToken cancel = default(CancellationToken))
        {
            if (!StreamSupported)
                throw new PlatformNotSupportedException("the plan stream needs WebSockets, which WebGL builds "
                                                        + "lack here: plan over HTTP (PlanAsync or PlanSession)");
            var stream = new PlanStream(baseUrl, apiKey, Timeout);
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
            return JsonConvert.DeserializeObject<T>(answer.Text, Json);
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
    /// a time. An error answer raises ExoserveException and leaves the connection open; a
    /// timeout or a cancellation aborts the socket (IsOpen turns false: open a new stream).
    /// </summary>
    public class PlanStream : IDisposable
    {
        readonly ClientWebSocket socket = new ClientWebSocket();
        readonly Uri uri;
        readonly TimeSpan timeout;
        readonly byte[] buffer = new byte[64 * 1024];
        long nextId;

        internal PlanStream(string baseUrl, string apiKey, TimeSpan timeout)
        {
            var ws = baseUrl.Replace("https://", "wss://").Replace("http://", "ws://");
            uri = new Uri(ws + "/v1/plan/stream");
            this.timeout = timeout;
            if (apiKey != null) socket.Options.SetRequestHeader("X-API-Key", apiKey);
        }

        /// <summary>Open, and neither closed nor aborted.</summary>
        public bool IsOpen { get { return socket.State == WebSocketState.Open; } }

        internal async Task ConnectAsync(CancellationToken cancel)
        {
            using (var limit = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                limit.CancelAfter(timeout);
                try
                {
                    await Bounded(socket.ConnectAsync(uri, limit.Token), limit.Token).ConfigureAwait(Continuations.OnContext);
                }
                catch (OperationCanceledException)
                {
                    if (cancel.IsCancellationRequested) throw;
                    throw new TimeoutException("stream " + uri + ": not open within " + timeout.TotalSeconds + " s");
                }
                catch (WebSocketException e)
                {
                    throw new ExoserveException(StatusOf(e), "stream " + uri + ": " + e.Message);
                }
            }
        }

        /// <summary>Await <paramref name="work"/>, but end at <paramref name="token"/> (the
        /// timeout or a cancellation) even where the socket does not watch it: Mono's
        /// ClientWebSocket (seen with Mono 6.8; Unity's runtime is Mono-based) waits for the
        /// handshake answer of a service that stopped without looking at the token. The socket
        /// is aborted then.</summary>
        async Task Bounded(Task work, CancellationToken token)
        {
            await Bounded(Wrap(work), token).ConfigureAwait(Continuations.OnContext);
        }

        async Task<T> Bounded<T>(Task<T> work, CancellationToken token)
        {
            if (!work.IsCompleted)
            {
                var ended = new TaskCompletionSource<bool>();
                using (token.Register(() => ended.TrySetResult(true)))
                {
                    if (await Task.WhenAny(work, ended.Task).ConfigureAwait(Continuations.OnContext) != work)
                    {
                        try { socket.Abort(); } catch (Exception) { }
                        Observe(work);
                        throw new OperationCanceledException(token);
                    }
                }
            }
            return await work.ConfigureAwait(Continuations.OnContext);
        }

        /// <summary>An abandoned task's failure is read, so it is not reported unobserved.</summary>
        static void Observe(Task work)
        {
            work.ContinueWith(t => t.Exception, TaskContinuationOptions.OnlyOnFaulted);
        }

        static async Task<bool> Wrap(Task work)
        {
            await work.ConfigureAwait(Continuations.OnContext);
            return true;
        }

        static int StatusOf(WebSocketException e)
        {
            var text = e.Message + (e.InnerException == null ? "" : e.InnerException.Message);
            foreach (var code in new[] { 401, 403, 404, 503 })
                if (text.Contains(code.ToString())) return code;
            return 0;
        }

        /// <summary>Plan one message. Without an id the stream numbers the messages.</summary>
        public async Task<StreamAnswer> PlanAsync(StreamRequest request,
                                                  CancellationToken cancel = default(CancellationToken))
        {
            if (request.Id == null) request.Id = ++nextId;
            var text = await SendRawAsync(ExoserveClient.Serialize(request), cancel).ConfigureAwait(Continuations.OnContext);
            return Read(text);
        }

        /// <summary>Plan a message already serialised (ExoserveClient.Serialize).</summary>
        public async Task<StreamAnswer> PlanJsonAsync(string json, CancellationToken cancel = default(CancellationToken))
        {
            return Read(await SendRawAsync(json, cancel).ConfigureAwait(Continuations.OnContext));
        }

        static StreamAnswer Read(string text)
        {
            var json = JObject.Parse(text);
            var error = json["error"];
            if (error != null)
            {
                var code = json["status_code"];
                throw new ExoserveException(code == null ? 422 : (int)code, (string)error["detail"]);
            }
            return json.ToObject<StreamAnswer>();
        }

        /// <summary>Send one text message as is and return the answer's text.</summary>
        public async Task<string> SendRawAsync(string text, CancellationToken cancel = default(CancellationToken))
        {
            using (var limit = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                limit.CancelAfter(timeout);
                try
                {
                    var bytes = Encoding.UTF8.GetBytes(text);
                    await Bounded(socket.SendAsync(new ArraySegment<byte>(bytes), WebSocketMessageType.Text, true, limit.Token),
                                  limit.Token).ConfigureAwait(Continuations.OnContext);
                    var answer = new StringBuilder();
                    WebSocketReceiveResult result;
                    do
                    {
                        result = await Bounded(socket.ReceiveAsync(new ArraySegment<byte>(buffer), limit.Token), limit.Token)
                            .ConfigureAwait(Continuations.OnContext);
                        if (result.MessageType == WebSocketMessageType.Close)
                            throw new ExoserveException(
                                result.CloseStatus.HasValue ? (int)result.CloseStatus.Value : 1006,
                                "stream closed: " + result.CloseStatusDescription);
                        answer.Append(Encoding.UTF8.GetString(buffer, 0, result.Count));
                    } while (!result.EndOfMessage);
                    return answer.ToString();
                }
                catch (OperationCanceledException)
                {
                    socket.Abort();
                    if (cancel.IsCancellationRequested) throw;
                    throw new TimeoutException("stream: no answer within " + timeout.TotalSeconds + " s");
                }
                catch (WebSocketException e)
                {
                    throw new ExoserveException(0, "stream: " + e.Message);
                }
            }
        }

        /// <summary>Closes without waiting: a close frame is sent if the socket is open, and the
        /// socket is released when that ends (never blocks the caller, e.g. Unity's main thread).
        /// </summary>
        public void Dispose()
        {
            if (socket.State != WebSocketState.Open)
            {
                socket.Dispose();
                return;
            }
            var closing = new CancellationTokenSource(TimeSpan.FromSeconds(1));
            Task close;
            try
            {
                close = socket.CloseOutputAsync(WebSocketCloseStatus.NormalClosure, "bye", closing.Token);
            }
            catch (Exception)
            {
                socket.Dispose();
                closing.Dispose();
                return;
            }
            close.ContinueWith(_ =>
            {
                socket.Dispose();
                closing.Dispose();
            }, TaskScheduler.Default);
        }
    }
}
