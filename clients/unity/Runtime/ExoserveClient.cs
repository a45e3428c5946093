// exoserve C# client: every endpoint of the v1 contract and the WebSocket stream.
// Core code needs only .NET (System.Net.Http, System.Net.WebSockets) and Newtonsoft.Json, so it
// compiles without Unity; Unity helpers live in UnityExtensions.cs behind UNITY_5_3_OR_NEWER.
using System;
using System.Net.Http;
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

    public class ExoserveClient : IDisposable
    {
        readonly HttpClient http;
        readonly string baseUrl;
        readonly string apiKey;
        readonly TimeSpan timeout;
        static readonly JsonSerializerSettings Json = new JsonSerializerSettings
        {
            NullValueHandling = NullValueHandling.Include,
            FloatFormatHandling = FloatFormatHandling.String,  // a NaN is sent as "NaN": a clear 422
        };

        /// <param name="baseUrl">e.g. http://127.0.0.1:8000</param>
        /// <param name="apiKey">sent as X-API-Key when not null</param>
        /// <param name="timeoutSeconds">per request</param>
        public ExoserveClient(string baseUrl = "http://127.0.0.1:8000", string apiKey = null,
                              double timeoutSeconds = 10.0)
        {
            this.baseUrl = baseUrl.TrimEnd('/');
            this.apiKey = apiKey;
            timeout = TimeSpan.FromSeconds(timeoutSeconds);
            http = new HttpClient { BaseAddress = new Uri(this.baseUrl + "/"), Timeout = timeout };
            if (apiKey != null) http.DefaultRequestHeaders.Add("X-API-Key", apiKey);
        }

        public void Dispose() { http.Dispose(); }

        public Task<Health> HealthAsync() { return Send<Health>(HttpMethod.Get, "v1/health", null); }
        public Task<ModelInfo> ModelAsync() { return Send<ModelInfo>(HttpMethod.Get, "v1/model", null); }

        public Task<KinematicsResponse> KinematicsAsync(KinematicsRequest request)
        {
            return Send<KinematicsResponse>(HttpMethod.Post, "v1/kinematics", request);
        }

        public Task<StiffnessResponse> StiffnessAsync(StiffnessRequest request)
        {
            return Send<StiffnessResponse>(HttpMethod.Post, "v1/stiffness", request);
        }

        public Task<PlanResponse> PlanAsync(PlanRequest request)
        {
            return Send<PlanResponse>(HttpMethod.Post, "v1/plan", request);
        }

        public Task<TrajectoryResponse> PlanTrajectoryAsync(TrajectoryRequest request)
        {
            return Send<TrajectoryResponse>(HttpMethod.Post, "v1/plan/trajectory", request);
        }

        /// <summary>Open the WebSocket stream (one plan per message).</summary>
        public async Task<PlanStream> OpenStreamAsync()
        {
            var stream = new PlanStream(baseUrl, apiKey, timeout);
            await stream.ConnectAsync().ConfigureAwait(false);
            return stream;
        }

        async Task<T> Send<T>(HttpMethod method, string path, object body)
        {
            var message = new HttpRequestMessage(method, path);
            if (body != null)
                message.Content = new StringContent(JsonConvert.SerializeObject(body, Json), Encoding.UTF8,
                                                    "application/json");
            using (var response = await http.SendAsync(message).ConfigureAwait(false))
            {
                var text = await response.Content.ReadAsStringAsync().ConfigureAwait(false);
                int status = (int)response.StatusCode;
                if (status >= 400) throw new ExoserveException(status, DetailOf(text));
                return JsonConvert.DeserializeObject<T>(text);
            }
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

        internal static string Serialize(object body) { return JsonConvert.SerializeObject(body, Json); }
    }

    /// <summary>/v1/plan/stream: send a StreamRequest, receive its StreamAnswer. An error answer
    /// raises ExoserveException and leaves the connection open.</summary>
    public class PlanStream : IDisposable
    {
        readonly ClientWebSocket socket = new ClientWebSocket();
        readonly Uri uri;
        readonly TimeSpan timeout;
        long nextId;

        internal PlanStream(string baseUrl, string apiKey, TimeSpan timeout)
        {
            var ws = baseUrl.Replace("https://", "wss://").Replace("http://", "ws://");
            uri = new Uri(ws + "/v1/plan/stream");
            this.timeout = timeout;
            if (apiKey != null) socket.Options.SetRequestHeader("X-API-Key", apiKey);
        }

        internal async Task ConnectAsync()
        {
            using (var cts = new CancellationTokenSource(timeout))
                await socket.ConnectAsync(uri, cts.Token).ConfigureAwait(false);
        }

        public async Task<StreamAnswer> PlanAsync(StreamRequest request)
        {
            if (request.Id == null) request.Id = ++nextId;
            var text = await SendRawAsync(ExoserveClient.Serialize(request)).ConfigureAwait(false);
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
        public async Task<string> SendRawAsync(string text)
        {
            using (var cts = new CancellationTokenSource(timeout))
            {
                var bytes = Encoding.UTF8.GetBytes(text);
                await socket.SendAsync(new ArraySegment<byte>(bytes), WebSocketMessageType.Text, true, cts.Token)
                    .ConfigureAwait(false);
                var buffer = new byte[64 * 1024];
                var answer = new StringBuilder();
                WebSocketReceiveResult result;
                do
                {
                    result = await socket.ReceiveAsync(new ArraySegment<byte>(buffer), cts.Token).ConfigureAwait(false);
                    if (result.MessageType == WebSocketMessageType.Close)
                        throw new ExoserveException(result.CloseStatus.HasValue ? (int)result.CloseStatus.Value : 1006,
                                                    "stream closed: " + result.CloseStatusDescription);
                    answer.Append(Encoding.UTF8.GetString(buffer, 0, result.Count));
                } while (!result.EndOfMessage);
                return answer.ToString();
            }
        }

        public void Dispose()
        {
            try
            {
                if (socket.State == WebSocketState.Open)
                    socket.CloseAsync(WebSocketCloseStatus.NormalClosure, "bye", CancellationToken.None).Wait(1000);
            }
            catch (Exception) { }
            socket.Dispose();
        }
    }
}
