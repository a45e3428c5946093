// The contract's closed vocabularies as C# enums, written and read as the service's strings
// ("saturated_low", "min_pressure", ...). A value a newer service adds reads as Unknown instead
// of failing the whole answer.
using System;
using System.Collections.Generic;
using Newtonsoft.Json;

namespace Exoserve
{
    /// <summary>A plan's outcome (GET /v1/model lists each with its meaning).</summary>
    [JsonConverter(typeof(ContractEnumConverter))]
    public enum PlanStatus
    {
        /// <summary>A value this client does not know (a newer service).</summary>
        Unknown = 0,
        /// <summary>The target is met.</summary>
        Ok,
        /// <summary>Too stiff to reach: the softest plan is returned.</summary>
        SaturatedLow,
        /// <summary>Too soft to reach: the stiffest plan is returned.</summary>
        SaturatedHigh,
        /// <summary>A joint cannot hold its torque within the pressure range.</summary>
        Infeasible,
        /// <summary>The best plan found, not proven optimal; the message says why.</summary>
        Approximate,
        /// <summary>The arm is not statically stable at this pose and load.</summary>
        Unstable,
        /// <summary>Planning stopped at the service's deadline (plan_deadline_ms, or the request's
        /// deadline_ms), whatever happened inside it: where the previous command was known
        /// (previous, the stream's last answer, t), the pressures moved from it by at most one
        /// frame of the valves' rate toward the best plan found; where none was, the
        /// least-pressure plan that holds the torque command. The stiffness reported is the one
        /// these pressures give, not the target. Never ok.</summary>
        TimedOut,
        /// <summary>The target's plan needs more pressure change than the valves make by this
        /// message's t (from the previous message's t on this arm): the reachable plan closest to
        /// the target. The stiffness reported is the one it achieves; TorqueCommand - JointTorque
        /// is the torque left unbalanced. Never ok.</summary>
        RateLimited,
    }

    /// <summary>What a plan minimises.</summary>
    [JsonConverter(typeof(ContractEnumConverter))]
    public enum Objective
    {
        Unknown = 0,
        /// <summary>The least total pressure.</summary>
        MinPressure,
        /// <summary>The least change from the previous plan (slow valves).</summary>
        Smooth,
    }

    /// <summary>Which arm of the exoskeleton.</summary>
    [JsonConverter(typeof(ContractEnumConverter))]
    public enum Arm
    {
        Unknown = 0,
        Right,
        Left,
    }

    /// <summary>The frame of every Cartesian input and output.</summary>
    [JsonConverter(typeof(ContractEnumConverter))]
    public enum Frame
    {
        Unknown = 0,
        /// <summary>The URDF's base frame: x forward, y left, z up (right-handed).</summary>
        Robot,
        /// <summary>Unity's axes relative to the robot base: x right, y up, z forward.</summary>
        Unity,
    }

    /// <summary>The model that gives every stiffness.</summary>
    [JsonConverter(typeof(ContractEnumConverter))]
    public enum StiffnessModel
    {
        Unknown = 0,
        /// <summary>Muscles + gravity + hand load: what the hand feels.</summary>
        Full,
        /// <summary>The muscles' joint stiffness only (the source paper's chain).</summary>
        Joints,
    }

    /// <summary>How a stiffness along a direction c is measured.</summary>
    [JsonConverter(typeof(ContractEnumConverter))]
    public enum Along
    {
        Unknown = 0,
        /// <summary>1 / (c' C c): the hand pushed along c [N/m].</summary>
        Force,
        /// <summary>c' K c: the hand moved along c [N/m].</summary>
        Motion,
    }

    /// <summary>Reads and writes the enums above as the contract's snake_case strings.</summary>
    [Preserve]
    public class ContractEnumConverter : JsonConverter
    {
        static readonly Dictionary<Type, Dictionary<string, object>> Parse =
            new Dictionary<Type, Dictionary<string, object>>();

        /// <summary>SaturatedLow -> "saturated_low".</summary>
        public static string Wire(object value)
        {
            var name = value.ToString();
            var text = new System.Text.StringBuilder(name.Length + 4);
            for (int i = 0; i < name.Length; i++)
            {
                if (char.IsUpper(name[i]) && i > 0) text.Append('_');
                text.Append(char.ToLowerInvariant(name[i]));
            }
            return text.ToString();
        }

        /// <summary>"saturated_low" -> SaturatedLow; an unknown string -> Unknown (0).</summary>
        public static object FromWire(Type type, string text)
        {
            Dictionary<string, object> map;
            lock (Parse)
            {
                if (!Parse.TryGetValue(type, out map))
                {
                    map = new Dictionary<string, object>();
                    foreach (var v in Enum.GetValues(type)) map[Wire(v)] = v;
                    Parse[type] = map;
                }
            }
            object value;
            return text != null && map.TryGetValue(text, out value) ? value : Enum.ToObject(type, 0);
        }

        public override bool CanConvert(Type objectType)
        {
            var t = Nullable.GetUnderlyingType(objectType) ?? objectType;
            return t.IsEnum;
        }

        public override void WriteJson(JsonWriter writer, object value, JsonSerializer serializer)
        {
            if (value == null) writer.WriteNull();
            else if ((int)value == 0)
                throw new JsonSerializationException(value.GetType().Name + ".Unknown cannot be sent: choose a value");
            else writer.WriteValue(Wire(value));
        }

        public override object ReadJson(JsonReader reader, Type objectType, object existingValue,
                                        JsonSerializer serializer)
        {
            var nullable = Nullable.GetUnderlyingType(objectType);
            if (reader.TokenType == JsonToken.Null) return nullable != null ? null : Enum.ToObject(objectType, 0);
            return FromWire(nullable ?? objectType, reader.Value as string);
        }
    }
}
