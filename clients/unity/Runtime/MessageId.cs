// A stream message's id: a string or an integer, as the contract allows, echoed in the answer.
using System;
using Newtonsoft.Json;

namespace Exoserve
{
    /// <summary>A stream message id: an integer or a string (the contract's two kinds).
    /// <c>request.Id = 7;</c> and <c>request.Id = "frame-7";</c> both work.</summary>
    [JsonConverter(typeof(MessageIdConverter))]
    [Preserve]
    public struct MessageId : IEquatable<MessageId>
    {
        public readonly long? Number;
        public readonly string Text;

        public MessageId(long number) { Number = number; Text = null; }

        public MessageId(string text)
        {
            if (text == null) throw new ArgumentNullException("text");
            Number = null;
            Text = text;
        }

        public bool IsNumber { get { return Number.HasValue; } }

        public static implicit operator MessageId(long number) { return new MessageId(number); }

        public static implicit operator MessageId(string text) { return new MessageId(text); }

        public bool Equals(MessageId other) { return Number == other.Number && Text == other.Text; }

        public override bool Equals(object obj) { return obj is MessageId && Equals((MessageId)obj); }

        public override int GetHashCode() { return Number.HasValue ? Number.Value.GetHashCode() : (Text ?? "").GetHashCode(); }

        public static bool operator ==(MessageId a, MessageId b) { return a.Equals(b); }

        public static bool operator !=(MessageId a, MessageId b) { return !a.Equals(b); }

        public override string ToString() { return Number.HasValue ? Number.Value.ToString() : Text; }
    }

    [Preserve]
    public class MessageIdConverter : JsonConverter
    {
        public override bool CanConvert(Type objectType)
        {
            return objectType == typeof(MessageId) || objectType == typeof(MessageId?);
        }

        public override void WriteJson(JsonWriter writer, object value, JsonSerializer serializer)
        {
            if (value == null) { writer.WriteNull(); return; }
            var id = (MessageId)value;
            if (id.IsNumber) writer.WriteValue(id.Number.Value);
            else writer.WriteValue(id.Text);
        }

        public override object ReadJson(JsonReader reader, Type objectType, object existingValue,
                                        JsonSerializer serializer)
        {
            switch (reader.TokenType)
            {
                case JsonToken.Null: return null;
                case JsonToken.Integer: return new MessageId(Convert.ToInt64(reader.Value));
                case JsonToken.String: return new MessageId((string)reader.Value);
                default: throw new JsonSerializationException("an id is a string or an integer, not " + reader.TokenType);
            }
        }
    }
}
