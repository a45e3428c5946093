// HTTP behind a small interface, so one client runs on every platform: UnityWebRequest inside
// Unity (UnityWebRequestTransport.cs, WebGL included), HttpClient elsewhere (this file).
using System;
using System.Collections.Generic;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>What came back: the HTTP status and the body's text (JSON).</summary>
    public struct HttpAnswer
    {
        public readonly int StatusCode;
        public readonly string Text;

        public HttpAnswer(int statusCode, string text)
        {
            StatusCode = statusCode;
            Text = text;
        }
    }

    /// <summary>One HTTP exchange. An implementation completes with the answer whatever its
    /// status code; it throws TimeoutException after <paramref name="timeout"/>,
    /// OperationCanceledException when <paramref name="cancel"/> fires, and
    /// ExoserveException with status 0 when nothing came back (refused, reset, DNS).</summary>
    public interface IHttpTransport : IDisposable
    {
        /// <param name="method">GET or POST</param>
        /// <param name="url">absolute URL</param>
        /// <param name="jsonBody">the request body, or null</param>
        /// <param name="headers">extra headers (X-API-Key), or null</param>
        /// <param name="timeout">the whole exchange's limit</param>
        /// <param name="cancel">cancels the exchange</param>
        Task<HttpAnswer> SendAsync(string method, string url, string jsonBody,
                                   IDictionary<string, string> headers, TimeSpan timeout,
                                   CancellationToken cancel);
    }

#if !(UNITY_WEBGL && !UNITY_EDITOR)
    /// <summary>IHttpTransport over System.Net.Http.HttpClient: the console harness, servers and
    /// desktop players. Not in WebGL builds, where HttpClient has no network.</summary>
    public sealed class HttpClientTransport : IHttpTransport
    {
        readonly System.Net.Http.HttpClient http;

        public HttpClientTransport()
        {
            // Timeouts are per call (below), not the HttpClient's one.
            http = new System.Net.Http.HttpClient { Timeout = System.Threading.Timeout.InfiniteTimeSpan };
        }

        public async Task<HttpAnswer> SendAsync(string method, string url, string jsonBody,
                                                IDictionary<string, string> headers, TimeSpan timeout,
                                                CancellationToken cancel)
        {
            var message = new System.Net.Http.HttpRequestMessage(new System.Net.Http.HttpMethod(method), url);
            if (jsonBody != null)
                message.Content = new System.Net.Http.StringContent(jsonBody, System.Text.Encoding.UTF8,
                                                                    "application/json");
            if (headers != null)
                foreach (var h in headers) message.Headers.TryAddWithoutValidation(h.Key, h.Value);
            using (var limit = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                limit.CancelAfter(timeout);
                try
                {
                    using (var response = await http.SendAsync(message, limit.Token).ConfigureAwait(false))
                    {
                        var text = await response.Content.ReadAsStringAsync().ConfigureAwait(false);
                        return new HttpAnswer((int)response.StatusCode, text);
                    }
                }
                catch (OperationCanceledException)
                {
                    if (cancel.IsCancellationRequested) throw;
                    throw new TimeoutException(method + " " + url + ": no answer within " + timeout.TotalSeconds + " s");
                }
                catch (System.Net.Http.HttpRequestException e)
                {
                    throw new ExoserveException(0, method + " " + url + ": " + (e.InnerException ?? e).Message);
                }
                catch (System.IO.IOException e)
                {
                    throw new ExoserveException(0, method + " " + url + ": " + e.Message);
                }
                finally { message.Dispose(); }
            }
        }

        public void Dispose() { http.Dispose(); }
    }
#endif
}
